"""RTDE endpoint: UR's RTDE and Dashboard server for one simulated arm."""
