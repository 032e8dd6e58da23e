"""Cameras: the camera protocol, the per-camera worker thread, and the libgphoto2 and Aravis adapters."""
