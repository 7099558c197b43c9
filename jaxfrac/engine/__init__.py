"""One run of many lanes: the contract both engines read (codes, row layouts, the stop rule),
the lane state, the pure-JAX loop, the C kernel and its FFI binding, the host-driven loops
(diffrax, quasi-static) and the Result they all return. Imports physics and methods."""
