"""The one analytics layer: a session's figures of merit from its telemetry samples, the
same for a stored session (the server), a simulated run (``rehab sim``) and a what-if
replay. Pure numpy, no I/O."""
