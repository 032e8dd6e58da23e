"""hwmocks: simulated devices and the synthetic studio (subject, hairstyles, virtual rig, renderer).

Only ``ui`` (the wiring) may import this package; the layering test enforces it.
"""
