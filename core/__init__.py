"""probeless-ar core: numpy + Open3D, no GL. See DESIGN.md for the conventions."""

__version__ = "0.1.0"
