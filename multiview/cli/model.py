"""``mvfuse model``: the fusion model as a file for other runtimes (``export --onnx``, ``compile``)."""

from __future__ import annotations

import argparse
import json

from multiview.cli import add_subcommand


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "model", "the fusion model for other runtimes (ONNX export, AOTInductor compile)",
                       "mvfuse model export --onnx fusion.onnx")
    msub = p.add_subparsers(dest="model_command", metavar="{export,compile}")
    e = add_subcommand(msub, "export", "write the per-frame fusion as one ONNX graph (+ a JSON sidecar)",
                       "mvfuse model export --onnx fusion.onnx   # or --frame-views 2 for the live path")
    e.add_argument("--onnx", required=True, metavar="FILE",
                   help="output graph (.onnx added when missing); FILE.json beside it records the body "
                        "fingerprint, sizes and opset (docs/fusion_model.md, 'One graph')")
    e.add_argument("--frame-views", type=int, metavar="V",
                   help="a graph for exactly one frame of V views (fixed shapes: about 1.7x faster at batch 1 "
                        "on ONNX Runtime, what a TensorRT engine wants); default: any batch and view count")
    _model_arguments(e, "print the sidecar as JSON")
    e.set_defaults(func=_export)
    c = add_subcommand(msub, "compile", "compile single frames of the fusion with AOTInductor into the cache "
                                        "(what --runtime aoti runs), ahead of the first live start",
                       "mvfuse model compile --views 1 2   # --rig auto with two cameras needs both")
    c.add_argument("--views", type=int, nargs="+", default=[2], metavar="V",
                   help="camera counts to compile for (default: 2); about 1.5 min each, once (a C++ compiler "
                        "is needed); already cached ones are only listed")
    _model_arguments(c, "print the packages as JSON")
    c.set_defaults(func=_compile)


def _model_arguments(p: argparse.ArgumentParser, json_help: str) -> None:
    """``--model``, ``--body`` and ``--json``, as every ``mvfuse model`` command takes them."""
    p.add_argument("--model", default="default", help="checkpoint (default: the shipped weights)")
    p.add_argument("--body", help="body model file the checkpoint was trained for (default: the stand-in)")
    p.add_argument("--json", action="store_true", help=json_help)


def _export(args: argparse.Namespace) -> int:
    from fusion_model import load_fusion_model
    from fusion_model.onnx_graph import export_onnx

    model = load_fusion_model(args.model, body=args.body)
    if args.frame_views is not None and args.frame_views < 1:
        raise SystemExit(f"--frame-views: expected a view count of at least 1, got {args.frame_views}")
    path = export_onnx(model, args.onnx, frame_views=args.frame_views)
    sidecar = json.loads(path.with_name(path.name + ".json").read_text())
    if args.json:
        print(json.dumps({"result": str(path), **sidecar}))
    else:
        print(f"wrote {path} and {path.name}.json (opset {sidecar['opset']}, digest {sidecar['model_digest']})")
    return 0


def _compile(args: argparse.Namespace) -> int:
    from fusion_model import load_fusion_model
    from fusion_model.aoti_graph import cached_package
    from fusion_model.graph_runtime import cache_file

    bad = [v for v in args.views if v < 1]
    if bad:
        raise SystemExit(f"--views: expected camera counts of at least 1, got {bad}")
    model = load_fusion_model(args.model, body=args.body)
    out = []
    for views in dict.fromkeys(args.views):
        cached = cache_file(model, "aoti", ".pt2", frame_views=views).exists()
        path = cached_package(model, views)
        meta = json.loads(path.with_name(path.name + ".json").read_text())
        out.append({"views": views, "package": str(path), "cached": cached, "compile_s": meta.get("compile_s")})
    if args.json:
        print(json.dumps({"result": out}))
    else:
        for row in out:
            how = "already in the cache" if row["cached"] else f"compiled in {row['compile_s']} s"
            print(f"{row['views']} view(s): {row['package']} ({how})")
    return 0
