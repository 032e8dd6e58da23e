"""hwmocks: device simulators only — a fake gpiod chip, stock ESPER TriggerBoxes on ptys, stock HID relay boards
on a pyusb backend, CH340 relay boards, replay cameras serving a recorded shoot, and the faults injected into them.

Each simulates a device's transport from its documented behaviour, so the real adapters in ``rig`` run on
top. Only ``ui`` (the wiring) may import this package; import-linter enforces it. The synthetic studio that
makes the subjects and shoots they replay is the separate package ``studio``.
"""
