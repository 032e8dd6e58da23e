"""rig: device protocols, real adapters (gpiod, pyserial, pyusb, gphoto2, Aravis) and rig configuration."""
