"""`armtwin fleet`: every armtwin cell on a plant's MQTT broker on one page, from their
Sparkplug B births, data and deaths (host.py: the host application; app.py: its page)."""
