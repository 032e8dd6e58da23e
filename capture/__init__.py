"""capture: the daemon (shot orchestration, shoot store, pipeline queue, HTTP API)."""
