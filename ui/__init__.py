"""ui: the command line, the booth page and the technician console; the only place that wires hwmocks."""
