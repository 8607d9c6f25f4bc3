"""Linear string stability of SUMO's IDM on the ring (Treiber & Kesting, ch. 15).

A platoon of cars ``a = f(s, v, v_lead)`` is string stable iff, at the equilibrium,
``f_v**2 - f_l**2 - 2 f_s >= 0`` (f_s, f_v, f_l: partial derivatives with respect to
gap, own speed and leader speed; from |G(iw)| <= 1 at small w of the follower's
transfer function G = (f_s + f_l s) / (s**2 - f_v s + f_s)).

    .venv/bin/python experiments/string_stability.py
"""

from __future__ import annotations

import argparse
import math

from scipy.optimize import brentq

V0, DELTA, S0, T, B, L_CAR = 7.0, 4.0, 2.0, 1.0, 1.5, 5.0


def idm(s: float, v: float, v_lead: float, a: float) -> float:
    s_star = S0 + max(0.0, v * T + v * (v - v_lead) / (2 * math.sqrt(a * B)))
    return a * (1 - (v / V0) ** DELTA - (s_star / s) ** 2)


def criterion(gap_m: float, a: float) -> tuple[float, float]:
    v_e = brentq(lambda v: idm(gap_m, v, v, a), 1e-9, V0 - 1e-9)
    h = 1e-6
    f_s = (idm(gap_m + h, v_e, v_e, a) - idm(gap_m - h, v_e, v_e, a)) / (2 * h)
    f_v = (idm(gap_m, v_e + h, v_e, a) - idm(gap_m, v_e - h, v_e, a)) / (2 * h)
    f_l = (idm(gap_m, v_e, v_e + h, a) - idm(gap_m, v_e, v_e - h, a)) / (2 * h)
    return v_e, f_v**2 - f_l**2 - 2 * f_s


def main() -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    loop_m, n_cars = 264.06, 21
    gap_all_idm = loop_m / n_cars - L_CAR
    gap_with_ego = (loop_m - n_cars * L_CAR - 5.27) / (n_cars - 1)  # automated ego at 5.27 m
    print("| accel [m/s²] | gap [m] | v_e [m/s] | f_v²-f_l²-2f_s [1/s²] | string stable |")
    print("|---|---|---|---|---|")
    for a in (0.5, 0.7, 0.75, 0.8, 0.815, 0.85, 0.9, 1.0):
        for gap in (gap_all_idm, gap_with_ego):
            v_e, c = criterion(gap, a)
            print(f"| {a:.3f} | {gap:.2f} | {v_e:.2f} | {c:+.4f} | {'yes' if c >= 0 else 'no'} |")


if __name__ == "__main__":
    main()
