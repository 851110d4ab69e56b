"""Fit model parameters to a target look and check the result with the hard model.

    python fitting/fit_look.py fitting/plate_look.toml
"""

import argparse

from jaxfilm import fit


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("request", help="TOML or JSON file: scene, steps, fit, seeds, [[target]]")
    args = ap.parse_args(argv)
    req = fit.load_request(args.request)
    result = fit.fit(req["scene"], req["targets"], req["names"], steps=req["steps"],
                     seeds=range(req["seeds"]), iterations=req["iterations"], progress=True)
    print(f"\nfitted in {result.seconds:.1f} s ({result.simulations} relaxed simulations):")
    for name in req["names"]:
        print(f"  {name} = {getattr(result.params, name):.6g}")
    print("\nhard model on fresh seeds (mean +- std) against the targets:")
    for (step, q), row in result.check.items():
        print(f"  step {step:5d} {q:24s} target {row['target']:.4g}  achieved {row['mean']:.4g}"
              f" +- {row['std']:.2g}  ({100 * row['relative_error']:.1f} % off)")


if __name__ == "__main__":
    main()
