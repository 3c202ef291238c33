"""The twin synchroniser: the fixed-rate control loop, its state estimate, execution
monitoring and jogging. `SyncLoop` is the entry point."""
