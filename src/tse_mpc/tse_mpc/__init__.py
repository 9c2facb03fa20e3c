"""EWMA filter, 2x2 MIMO MPC, PI baseline and fuzzy multimodel controllers for the twin screw extruder."""
