"""coupling sub-package."""
