"""The simulated quadrotor: rigid-body dynamics, fault models and the MAVLink vehicle server."""
