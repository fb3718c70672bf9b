"""The lowest layer: what every other package may import (errors, the version)."""
