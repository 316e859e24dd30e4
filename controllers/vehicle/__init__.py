"""The vehicle under the MPC: its physical model read from the MJCF, control allocation, and the
low-level velocity loops that turn body-velocity commands into actuator controls. Imports no MPC."""
