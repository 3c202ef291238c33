"""The serial link to the arm's controller: framing, messages and the pyserial transport."""
