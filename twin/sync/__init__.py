"""The twin synchroniser: the fixed-rate control loop (`SyncLoop`, the entry point; in a
process of its own, `SyncProcess`), its typed commands, executor, supervisor, state estimate,
execution monitoring and jogging."""
