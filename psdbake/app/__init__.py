"""The front end: commands (cli), inspect, pose, init and their views."""
