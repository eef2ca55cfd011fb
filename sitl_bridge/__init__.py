"""sitl_bridge: a JSBSim quadrotor, an ADRC attitude controller tuned online by DDPG, and a
MAVLink SITL bridge between them and a ground station."""

__version__ = "0.1.0"
