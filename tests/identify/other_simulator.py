"""An independent simulator of the asymmetric plant, and an independent least-squares check.

  python other_simulator.py simulate EXCITATION.csv OUT.csv
      Follows the reference (t,x,y,vx,vy,ax,ay, as `trident identify --dynamics
      --excitation-out X.csv` writes it) with computed-torque control on the plant's TRUE model,
      2 ms zero-order hold, no delay, integrated by explicit midpoint (RK2) at 0.25 ms — not
      Trident's RK4 at 0.1 ms — with the dynamics written again from nct.md section 2 in numpy.
      Writes a CSV in the documented layout: t,x,y,tau1,tau2,tau3,qa1,qa2,qa3.
  python other_simulator.py truth
      Prints the asymmetric plant's 13 true base parameters as JSON (from its physical values).
  python other_simulator.py lstsq ROWS.csv
      numpy least squares on the equations the fit solved (`--regressor-out`): prints the 13
      parameters and their standard errors as JSON.
"""
import json
import sys

import numpy as np

BASES = np.array([[0.0, 0.25], [0.433, 0.0], [0.433, 0.5]])
L1 = L2 = 0.244
# The shipped description's physical values, and the asymmetric plant's differences.
I1, M1, R1 = 0.0040, 0.8, 0.10
I2, M2, R2 = 0.0022, 0.45, 0.122
JR = 50.0**2 * 3.4e-5
ROTOR = [1.3, 0.8, 1.0]
PASSIVE = [1.0, 1.0, 1.25]
ME = 0.4 + 0.5
FC = np.array([1.4, 1.7, 1.2])
FV = np.array([0.6, 0.9, 0.75])
EPS = 0.005


def chain_params(i):
    a1 = I1 + M1 * R1**2 + JR * ROTOR[i] + PASSIVE[i] * M2 * L1**2
    a2 = PASSIVE[i] * (I2 + M2 * R2**2)
    a3 = PASSIVE[i] * M2 * L1 * R2
    return a1, a2, a3


PARAMS = [chain_params(i) for i in range(3)]


def u(a):
    return np.array([np.cos(a), np.sin(a)])


def n(a):
    return np.array([-np.sin(a), np.cos(a)])


def chain_angles(o, i):
    d = o - BASES[i]
    rho = np.hypot(d[0], d[1])
    gamma = np.arctan2(d[1], d[0])
    cb = (rho**2 - L1**2 - L2**2) / (2 * L1 * L2)
    tb = -np.arccos(np.clip(cb, -1.0, 1.0))
    ta = gamma - np.arctan2(L2 * np.sin(tb), L1 + L2 * np.cos(tb))
    return ta, ta + tb


def dynamics(o, v):
    """Me, Ce, S and the joint rates at position o, velocity v."""
    me = ME * np.eye(2)
    ce = np.zeros((2, 2))
    s = np.zeros((3, 2))
    for i in range(3):
        ta, phi = chain_angles(o, i)
        j = np.column_stack([L1 * n(ta), L2 * n(phi)])
        g = np.linalg.inv(j)
        ta_d, phi_d = g @ v
        j_d = np.column_stack([-L1 * u(ta) * ta_d, -L2 * u(phi) * phi_d])
        g_d = -g @ j_d @ g
        a1, a2, a3 = PARAMS[i]
        cb, sb = np.cos(phi - ta), np.sin(phi - ta)
        m = np.array([[a1, a3 * cb], [a3 * cb, a2]])
        c = a3 * sb * np.array([[0.0, -phi_d], [ta_d, 0.0]])
        me += g.T @ m @ g
        ce += g.T @ (m @ g_d + c @ g)
        s[i] = g[0]
    return me, ce, s


def friction(rates):
    return FC * np.tanh(rates / EPS) + FV * rates


def simulate(excitation, out):
    ref = np.loadtxt(excitation, delimiter=",", skiprows=1)
    period, sub = 0.002, 8
    h = period / sub
    o = ref[0, 1:3].copy()
    v = np.zeros(2)
    kp, kd = 20000.0, 150.0
    rows = []
    for k in range(len(ref)):
        t, xd, vd, ad = ref[k, 0], ref[k, 1:3], ref[k, 3:5], ref[k, 5:7]
        me, ce, s = dynamics(o, v)
        force = me @ (ad + kp * (xd - o) + kd * (vd - v)) + ce @ v
        tau = s @ np.linalg.solve(s.T @ s, force) + friction(s @ v)
        qa = [chain_angles(o, i)[0] for i in range(3)]
        rows.append([t, o[0], o[1], *tau, *qa])

        def accel(p, w):
            me, ce, s = dynamics(p, w)
            return np.linalg.solve(me, s.T @ (tau - friction(s @ w)) - ce @ w)

        for _ in range(sub):
            a = accel(o, v)
            om, vm = o + 0.5 * h * v, v + 0.5 * h * a
            o, v = o + h * vm, v + h * accel(om, vm)
    header = "t,x,y,tau1,tau2,tau3,qa1,qa2,qa3"
    np.savetxt(out, np.array(rows), delimiter=",", header=header, comments="", fmt="%.12e")


def truth():
    base = []
    for i in range(3):
        a1, a2, a3 = PARAMS[i]
        base.append(a1 - a3 * L1 / L2)
    for i in range(3):
        a1, a2, a3 = PARAMS[i]
        base.append(a2 - a3 * L2 / L1)
    base.append(ME + sum(p[2] for p in PARAMS) / (L1 * L2))
    base += list(FC) + list(FV)
    print(json.dumps(base))


def lstsq(path):
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    y_mat, y = data[:, :13], data[:, 13]
    theta, rss, rank, _ = np.linalg.lstsq(y_mat, y, rcond=None)
    resid = y - y_mat @ theta
    sigma2 = resid @ resid / (len(y) - 13)
    cov = sigma2 * np.linalg.inv(y_mat.T @ y_mat)
    print(json.dumps({"theta": theta.tolist(), "stderr": np.sqrt(np.diag(cov)).tolist(),
                      "rank": int(rank)}))


if __name__ == "__main__":
    what = sys.argv[1]
    if what == "simulate":
        simulate(sys.argv[2], sys.argv[3])
    elif what == "truth":
        truth()
    elif what == "lstsq":
        lstsq(sys.argv[2])
    else:
        sys.exit(f"unknown command {what}")
