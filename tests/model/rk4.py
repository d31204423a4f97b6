"""A classical Runge–Kutta step for the model tests (independent of sim/'s integrator)."""


def rk4_step(f, x, h):
    """One classical Runge–Kutta step of ẋ = f(x); works on numpy arrays and CasADi symbols."""
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
