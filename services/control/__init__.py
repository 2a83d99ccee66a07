"""The control service: NMPC with control barrier functions, and the watchdog."""
