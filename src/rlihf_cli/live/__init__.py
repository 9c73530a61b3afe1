"""Closed-loop EEG over Lab Streaming Layer: the trainer's live feedback path and the simulated subject."""
