"""The simulated rig: its configuration, the servovalve, the plant, the sensors,
and the identification of the controller's model on a rig."""
