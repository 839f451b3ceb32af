"""Mass-proportional viscous damping, centred in time (deck key ``run.damping``).

Every particle that is not held by a ``[[boundary]]`` feels

.. math::

    \\mathbf f_i^{d} = -m_i \\alpha \\mathbf v_i ,

with ``alpha`` [1/s] the same for all particles (Rayleigh mass-proportional
damping: every vibration mode loses amplitude as ``exp(-alpha t / 2)``; a
lone body's velocity decays as ``exp(-alpha t)``).

Leapfrog keeps velocities at half steps, so ``v_k`` at the whole step where
the forces act is not known yet. Taking the lagging ``v_{k-1/2}`` would make
the scheme first order; this module takes the centred
``v_k = (v_{k-1/2} + v_{k+1/2}) / 2``, which makes the damped step

.. math::

    \\mathbf v_{k+1/2} = \\mathbf v_{k-1/2}
        + \\Delta t \\left(\\mathbf a_k - \\alpha \\mathbf v_k\\right)
    \\quad\\Longleftrightarrow\\quad
    \\mathbf v_k = \\frac{\\mathbf v_{k-1/2} + \\tfrac{\\Delta t}{2} \\mathbf a_k}
                      {1 + \\alpha \\Delta t / 2}

(the central-difference scheme with viscous damping: second order, and for
``alpha = 0`` exactly Eq. 17). It is explicit: once every other force on a
row is summed into ``f``, :func:`add_damping` adds ``-m alpha v_k`` to it and
the ordinary leapfrog update (:func:`pmpar.kernels.leapfrog`) does the rest,
so the kernels are untouched. The price: the step loop does not fuse the
leapfrog into the bond kernel while damping is on (the force of a row is
only complete after this pass).

The energy it takes out between whole steps is ``dt m alpha |v_k|^2`` per
particle (the work of ``f^d`` over the centred displacement
``x_{k+1/2} - x_{k-1/2} = dt v_k``); :class:`pmpar.sim.Simulation` adds it up
by the same trapezoid rule as the supports' work and reports it as
``damping_work``, which enters the energy ledger.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, error_model="numpy")
def add_damping(v, f, mat, mass_of_mat, n_owned, bc, alpha, dt, first):
    """Add the centred damping force ``-m alpha v_k`` to the free owned rows of ``f``.

    Parameters
    ----------
    v : (n, d) float64
        ``v_{k-1/2}`` [m/s] (``v_0`` when ``first``).
    f : (n_owned, d) float64
        Every other force at ``x_k`` [N]; the damping force is added in place.
    mat : (n,) int
        Material index per row.
    mass_of_mat : (n_mat,) float64
        Particle mass per material [kg].
    n_owned : int
        Rows owned by this rank (the first ``n_owned``).
    bc : (n,) int
        Boundary index (``>= 0``: velocity held; such rows are not damped).
    alpha : float
        Damping rate [1/s].
    dt : float
        Time step [s].
    first : bool
        Step 0: ``v`` holds ``v_0`` itself (the starter, Eq. 16).

    Returns
    -------
    float
        Damping power at step ``k`` on these rows, ``sum m alpha |v_k|^2`` [W].
    """
    d = f.shape[1]
    inv = 1.0 / (1.0 + 0.5 * alpha * dt)
    half = 0.5 * dt
    power = 0.0
    for i in range(n_owned):
        if bc[i] >= 0:
            continue
        m = mass_of_mat[mat[i]]
        s = 0.0
        for c in range(d):
            if first:
                vk = v[i, c]
            else:
                vk = (v[i, c] + half * (f[i, c] / m)) * inv
            f[i, c] += -m * alpha * vk
            s += vk * vk
        power += m * alpha * s
    return power
