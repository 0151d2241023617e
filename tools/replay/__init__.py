"""`absim replay`: recorded CAN logs of any format python-can reads, through the ECU's observer (and in shadow its
controller), or onto a live bus."""
