"""Offline gain tuning: the ecological systems algorithm (``esa``) and the SMC tuner on the
flight core's step test (``tuner``).

Must not import: pymavlink or zenoh (tuning is offline; ``gcs_tools.tune_cli`` talks to a
vehicle).
"""
