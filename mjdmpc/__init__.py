"""mjdmpc package."""
