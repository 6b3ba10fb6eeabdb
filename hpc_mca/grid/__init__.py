"""grid sub-package."""
