"""hil_runner package."""
