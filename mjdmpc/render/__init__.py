"""Off-screen rendering: the GL backend, a recorded run replayed at a video's frame times, the
camera, the markers added to the MuJoCo scene, the overlay, the frames and the video files made of
them. May import ``mjdmpc.sim`` (the scene), the recorder, metrics and the palette; never runs a
loop."""
