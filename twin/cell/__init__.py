"""The pick-and-place cell: the sequencer (sequencer.py) and its accounting (ledger.py)."""
