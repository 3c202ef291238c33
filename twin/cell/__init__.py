"""The pick-and-place cell: its operator side and thread (sequencer.py), one cycle per piece
(cycle.py), its moves (mover.py), its pure decisions (decisions.py), its own faults
(faults.py), its accounting (ledger.py) and a piece's record in it (piece.py), its
settings and the status it shows."""
