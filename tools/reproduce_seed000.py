"""Seed 000's formation flight in its linear model, on the distributed MPC of offboard.

    python tools/reproduce_seed000.py [--json OUT] [--scheme gauss_seidel|jacobi]
                                      [--qp condensed-daqp|sparse-osqp]
                                      [--centralised | --nlp]

Prints the figures beside the seed's and, with ``--json``, writes them: ``J_nash`` (seed
000's index, equation 16, of the first decision's Nash solution; the seed reports
11773.5), ``iterations``, ``min_separation_m``, ``terminal_pos_error_m``,
``terminal_vel_error_m_s``, ``time_s`` and ``pos_m`` (``[vehicle][k][3]``, the flown
trajectory every dt over the whole flight) and ``timing``. ``--centralised`` solves one
QP over the fleet per iteration (seed 000's Table 1) instead of the per-vehicle QPs;
``--nlp`` each vehicle's circular-constraint NLP on IPOPT (Table 2) instead of its QP.
``--qp`` is each vehicle's QP: condensed (the states eliminated) on DAQP, the default
and the faster here (docs/benchmarks.md), or sparse (the states kept) on OSQP.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from offboard.planning.dmpc import seed000

QP_FORMS = {"condensed-daqp": ("condensed", "daqp"), "sparse-osqp": ("sparse", "osqp")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    ap.add_argument("--scheme", choices=("gauss_seidel", "jacobi"), default="gauss_seidel")
    ap.add_argument("--qp", choices=tuple(QP_FORMS), default="condensed-daqp",
                    help="each vehicle's QP: its formulation and solver")
    kind = ap.add_mutually_exclusive_group()
    kind.add_argument("--centralised", action="store_true",
                      help="one QP over the fleet (seed 000's Table 1)")
    kind.add_argument("--nlp", action="store_true",
                      help="each vehicle's circular-constraint NLP on IPOPT (Table 2)")
    args = ap.parse_args()
    formulation, qp_solver = QP_FORMS[args.qp]
    r = seed000.fly(seed000.settings(scheme=args.scheme, solver="nlp" if args.nlp else "qp",
                                     formulation=formulation, qp_solver=qp_solver),
                    centralised=args.centralised)
    t = r["timing"]
    variant = "centralised" if args.centralised else "distributed, NLP" if args.nlp \
        else "distributed"
    print(f"{variant}: "
          f"J_nash {r['J_nash']:.1f} (seed 000: {r['J_seed']}), "
          f"{r['iterations']} iterations at the first decision"
          f"{'' if r['converged'] else ' (not converged)'}")
    print(f"min separation {r['min_separation_m']:.2f} m (R = {seed000.R_M:g} m); terminal "
          f"error {r['terminal_pos_error_m']:.2e} m, {r['terminal_vel_error_m_s']:.2e} m/s; "
          f"{r['fallbacks']} fallbacks")
    print(f"whole flight {t['total_s']:.3f} s: {t['decisions']} decisions, {t['qp_solves']} QPs, "
          f"the solver's own time {t['osqp_solve_s']:.3f} s, the calls {t['qp_wall_s']:.3f} s")
    if args.json is not None:
        args.json.write_text(json.dumps(r, indent=1))
        print(f"wrote {args.json}")
    # R, to DAQP's feasibility tolerance (1e-6) on a separation row its solution holds
    # binding (the condensed QP's)
    ok = (r["min_separation_m"] >= seed000.R_M - 1e-6 and r["terminal_pos_error_m"] <= 0.5
          and r["terminal_vel_error_m_s"] <= 0.5 and r["J_nash"] <= 1.02 * r["J_seed"])
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
