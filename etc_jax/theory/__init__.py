"""The paper's conditions, no simulation (LMI, spectral bound): may import only core, execution, problem."""
