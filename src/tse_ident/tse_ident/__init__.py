"""System identification toolbox: excitation design, ARX/ARMAX/OE/BJ estimation, validation and model files."""
