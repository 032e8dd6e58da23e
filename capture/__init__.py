"""capture: the daemon that turns one button press into a stored, verified shoot of every camera.

Modules, bottom up:

- :mod:`capture.logcontext` the shoot id every log record of a shot and of its pipeline job carries
- :mod:`capture.pipeline` the ``Pipeline`` protocol: what the queue runs on a stored shoot
- :mod:`capture.state`   the shot state machine (explicit transition table; history into the manifest)
- :mod:`capture.events`  the event bus (ids for SSE resume, bounded subscriber queues)
- :mod:`capture.devices` the trigger and the cameras behind their worker threads; health of every device
- :mod:`capture.store`   the shoot store: staging + journal, atomic commit into ``shoots/``, ``failed/``
- :mod:`capture.kinds`   what a shot is of (``hair`` / ``calibration``)
- :mod:`capture.calibration` the rig calibration a shot is checked against and stored with
- :mod:`capture.jpeg`    JPEG inspection (complete, well-formed, decodable)
- :mod:`capture.verify`  the frame checks: download digest, JPEG, size against the calibration, capture spread
- :mod:`capture.buses`   at most N downloads at once per USB bus
- :mod:`capture.shot`    one shot: arm, fire, collect, verify, store; resume after a crash
- :mod:`capture.queue`   the persistent pipeline queue (sqlite) and its worker thread
- :mod:`capture.daemon`  owns all of the above: one shot at a time, status, clean start/stop
- :mod:`capture.clients` the client address (trusted proxies) and the limit of wrong credentials per address
- :mod:`capture.api`     the one control API (FastAPI): pluggable auth (bearer token or page session → role), server-sent events

Layering: capture uses ``rig`` (device protocols), ``recon`` (the shoot layout) and ``hairfit``; it never
imports ``hwmocks`` — simulated devices are wired in by ``ui.wiring``.
"""
