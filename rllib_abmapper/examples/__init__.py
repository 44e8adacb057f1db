"""Example environments that show the AB-Mapper module outside the package's own grid world."""
