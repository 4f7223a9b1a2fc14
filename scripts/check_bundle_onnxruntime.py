#!/usr/bin/env python3
"""Runs every ONNX network of a ceer bundle with onnxruntime on the bundle's reference inputs
and compares with the training model's recorded outputs (reference_io.json).

Dev tool only, never a runtime dependency:  pip install onnxruntime numpy
Usage:  scripts/check_bundle_onnxruntime.py --bundle DIR [--tol 1e-4]
Prints one line per network and the overall max abs error; exit 1 if it exceeds --tol.
"""

import argparse
import json
import pathlib
import sys

import numpy as np
import onnxruntime as ort


def check_network(bundle: pathlib.Path, name: str, net: dict, samples: dict) -> float:
    """Max |onnxruntime - training model| of one network on its reference samples."""
    sess = ort.InferenceSession(str(bundle / net["onnx"]), providers=["CPUExecutionProvider"])
    inputs = [i.name for i in sess.get_inputs()]
    outputs = [o.name for o in sess.get_outputs()]
    if inputs != ["obs"] or outputs != ["action"]:
        raise SystemExit(f"{net['onnx']}: inputs {inputs}, outputs {outputs}; want ['obs'] -> ['action']")
    x = np.asarray(samples["inputs"], dtype=np.float32)
    want = np.asarray(samples["outputs"], dtype=np.float32)
    if x.shape[1] != net["input_dim"] or want.shape[1] != net["output_dim"]:
        raise SystemExit(f"{name}: reference shapes {x.shape} -> {want.shape} do not fit the manifest")
    (got,) = sess.run(["action"], {"obs": x})
    err = float(np.max(np.abs(got - want)))
    print(f"{name}: {net['onnx']} on {x.shape[0]} reference inputs, max abs err {err:.3e}")
    return err


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", required=True, type=pathlib.Path)
    ap.add_argument("--tol", type=float, default=1e-4)
    args = ap.parse_args()
    manifest = json.loads((args.bundle / "manifest.json").read_text())
    if manifest.get("format") != "ceer-bundle/1":
        raise SystemExit(f"{args.bundle / 'manifest.json'}: format {manifest.get('format')!r}")
    refs = json.loads((args.bundle / manifest["reference_io"]).read_text())
    worst = 0.0
    for name, net in sorted(manifest["networks"].items()):
        worst = max(worst, check_network(args.bundle, name, net, refs["networks"][name]))
    print(f"onnxruntime {ort.__version__}: {len(manifest['networks'])} network(s), max abs err {worst:.3e} (tol {args.tol:g})")
    return 0 if worst <= args.tol else 1


if __name__ == "__main__":
    sys.exit(main())
