"""The PCC robot: parameters, segment closed forms, chain of frames, kinematics, dynamics."""
