"""idrive."""
