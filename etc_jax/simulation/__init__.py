"""simulate() and its step: may import only core, execution, problem, theory and mechanisms."""
