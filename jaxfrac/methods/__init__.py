"""How time is stepped: the explicit Runge-Kutta tables, the stabilized RKC methods, and the
quasi-static limit v_s -> 0. Imports :mod:`jaxfrac.physics` only."""
