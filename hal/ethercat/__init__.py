"""EtherCAT-style cyclic drives: frames, master, CiA 402."""
