"""Motion clips on our character: data structure, kinematics, importers and the library."""
