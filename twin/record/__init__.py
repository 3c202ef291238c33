"""What the twin keeps: the recorder (events, faults, commands, motions, telemetry), the fault
catalogue and manager, and the SQLite set-up every database shares."""
