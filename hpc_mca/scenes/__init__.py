"""scenes sub-package."""
