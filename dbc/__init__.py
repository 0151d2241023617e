"""The contract between the simulator and the ECU: the DBC file, its codec and absim's error tree."""
