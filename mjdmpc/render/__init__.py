"""Off-screen rendering: the GL backend, frames of a recorded run in the MuJoCo scene, the video
files made of them. May import ``mjdmpc.sim`` (the scene) and the recorder; never runs a loop."""
