"""The MuJoCo stand-in for the pouring cell."""
