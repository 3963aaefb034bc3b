"""Hardware in the loop over LCM: the plant node, the scenario runner and its
processes, the event schedule, logs, and the Modbus virtual rig of the hwio chain."""
