"""The certified core: spec -> model -> discretize -> design (LMI) -> quantize -> certify,
with the state bounds (polytope), the fixed-point contract (fixedpoint) and its Python
integer reference (reference); ``pipeline.build`` runs the chain."""
