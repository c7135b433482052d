"""The digital twin: helium properties, the plant and its valves, the numba integrator, a
trial's settings and their draw, the kernel, simulate, the SciPy reference and the valve
instruments and their causal features."""
