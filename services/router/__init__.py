"""Zenoh router (hub) service."""
