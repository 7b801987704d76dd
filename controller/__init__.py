"""astroclimb controller: robot model, planning, runtime; knows no concrete backend."""
