"""engine: the time loop that drives the solvers, diagnostics and outputs."""
