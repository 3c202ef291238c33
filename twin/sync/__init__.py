"""The twin synchroniser: the fixed-rate control loop (`SyncLoop`, the entry point; in a
process of its own, `SyncProcess`), its pace, typed commands, executor, supervisor, state
estimate, execution monitoring and jogging."""
