"""What the model is: the lattice, the disorder, forces and energies, the breaking criteria, the
connectivity of the walls, the quasi-static linear response and effective-medium theory.

This layer imports nothing of jaxfrac but :mod:`jaxfrac._errors` (enforced by the
import-linter contract in ``pyproject.toml``)."""
