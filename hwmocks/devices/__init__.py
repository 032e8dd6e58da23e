"""Simulated devices: fake gpiod chip, trigger box on a pty, pyusb backend, replay cameras, fault injection."""
