"""The ``patchpose`` command. Each subcommand lives in its own module and is imported only when run,
so the service's install never needs torch and ``patchpose serve`` never imports training code."""

from __future__ import annotations

import importlib
import sys

# name -> (module, function taking argv, one-line help). Training modules need the ``train`` extra.
SUBCOMMANDS: dict[str, tuple[str, str, str]] = {
    "serve": ("service.server", "main", "serve the models in a directory over HTTP (uvicorn)"),
    "synth": ("training.synth", "main", "render a synthetic BOP dataset of one object"),
    "train": ("training.train", "main", "train one object's patch-heatmap network"),
    "fit": ("training.fit", "main", "one object's model from its mesh: renders, phases, export, calibration, card"),
    "export": ("training.export", "main", "export a checkpoint to ONNX with metadata"),
    "train-baseline": ("training.baselines.train", "main", "train a holistic baseline (BB8 or CPM) of one object"),
    "export-baseline": ("training.baselines.export", "main", "export a baseline checkpoint to ONNX with metadata"),
    "calibrate": ("training.calibrate", "main", "measure a patch network's depth bias for rescaling (ONNX metadata)"),
    "eval": ("training.eval.cli", "main", "evaluate models on a BOP split (results.csv, metrics.json)"),
    "suite": ("training.suite", "main", "generate the versioned occlusion benchmark test suite (BOP)"),
    "plot-curves": ("training.plots", "main", "overlay the accuracy curves of several evaluations in one PNG"),
    "bench": ("training.bench.cli", "main", "measure the roofline, the model alone and /pose latency side by side"),
}


def usage() -> str:
    lines = ["usage: patchpose COMMAND [ARGS...]", "", "commands:"]
    width = max(map(len, SUBCOMMANDS))
    lines += [f"  {name:<{width}} {help_}" for name, (_, _, help_) in SUBCOMMANDS.items()]
    lines += ["", "patchpose COMMAND --help shows a command's arguments."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        print(f"patchpose: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module_name, func_name, _ = SUBCOMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        extra = "the 'train' extra (pip install 'patchpose[train]')" if module_name.startswith("training") else ""
        print(
            f"patchpose {name}: cannot import {exc.name!r}; install {extra or 'the missing package'}",
            file=sys.stderr,
        )
        return 1
    result = getattr(module, func_name)(rest)
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
