"""The operator's console: `hil monitor` (a listen-only view of a running controller: ``view``, the
terminal UI ``tui``), `hil ctl` (operator commands as a supervisor: ``supervisor``), and a recorded CAN log
turned back into the service's telemetry for `hil report` (``replay``)."""
