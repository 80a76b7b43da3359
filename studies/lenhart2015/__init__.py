"""The measured knee lenhart2015: its knee file built from the vendored OpenSim model and meshes
(:mod:`studies.lenhart2015.make_knee`) and its comparison with the peer and the experiments."""
