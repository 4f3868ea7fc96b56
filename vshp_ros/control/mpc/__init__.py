"""The MPC of docs/architecture.md §9 (paper Sections II-III), split as do-mpc splits model and controller:

- `model`: the continuous model f(x, u, d), x = [Δf, g, q, q_hr, h_st, ω], u = [P_g*, g*],
  d = P_pb, its analytic Jacobians and the linearisation point (the hydraulic block is the
  shared models.hydraulics);
- discretisation: control.discretise (shared with the Kalman filter), zero-order hold (default)
  or forward Euler (the paper's eq. (dis));
- `qp`: the QP's layout (blocks, weights, limits) and one step's data; `condensed` (states
  eliminated, 46 variables) and `sparse` (states kept, for OSQP) build it;
- `solvers`: DAQP on the condensed QP (default) and OSQP on the sparse QP;
- `controller`: one step with fallback to the shifted plan and projection onto the hard limits.

Choices beyond the paper (see the report/README): S_q = 1e4 (with the paper's 1, q falls to
~0.1 after the load drop); a Δg* cost of 30 per block boundary; P_g rows soft; and while the
VSG's command is outside the converter range the model uses the clipped P_g (the clip
linearised at the current point), so P_g* does not wind down during a unit loss.
"""
