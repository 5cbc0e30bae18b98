"""``robossm bench ...``: benchmarks that print measured figures (never asserted as tests).

    robossm bench runtime [--prompt-demos 1,2,4,8,16,32] [--steps 200] [--demo-len 200] [--json PATH] [--threads N]
    robossm bench scan    [--threads N] [--json PATH]      # Longhorn whole-sequence paths compared
    robossm bench train   [--models robossm icrt] [--configs cpu paper] [--threads 2] [--json PATH]
    robossm bench prefill [--demos 32] [--paths blockwise blockwise+compile fused] [--cold-numba]
    robossm bench roofline [--threads N]                   # sgemm peak of this machine
    robossm bench ros ...                                  # serving figures over DDS (robossm_ros.bench.ros_latency)
    robossm bench sim     [--sizes 64,128] [--json PATH] [--picture PNG]   # simulator step: full vs fast render detail
"""
from __future__ import annotations

import argparse

import torch

from robossm_ros.bench import prefill, ros_latency, runtime, scan, sim, train


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def _positive(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def _threads(args) -> None:
    if args.threads:
        torch.set_num_threads(args.threads)


def _runtime(args) -> int:
    _threads(args)
    runtime.run(args.prompt_demos, steps=args.steps, demo_len=args.demo_len, preset=args.preset,
                compile=args.compile, image_size=args.image_size, json_path=args.json, seed=args.seed)
    return 0


def _scan(args) -> int:
    _threads(args)
    scan.run(infer_steps=args.infer_steps, train_steps=args.train_steps, train_batch=args.train_batch,
             d_inner=args.d_inner, d_state=args.d_state, json_path=args.json, compile=args.compile)
    return 0


def _train(args) -> int:
    train.run(models=args.models, configs=args.configs, threads=args.threads, reps=args.reps,
              baseline_reps=args.baseline_reps, demo_len=args.demo_len, bags=args.bags, json_path=args.json,
              end_to_end_fused=args.end_to_end_fused)
    return 0


def _prefill(args) -> int:
    prefill.run(checkpoint=args.checkpoint, paths=args.paths, demos=args.demos, demo_len=args.demo_len,
                reps=args.reps, threads=args.threads, cold_numba=args.cold_numba, json_path=args.json)
    return 0


def _roofline(args) -> int:
    _threads(args)
    peaks = runtime.measure_matmul_peak()
    for shape, gflops in peaks.items():
        print(f"sgemm {shape}: {gflops:.0f} GFLOP/s")
    print(f"peak: {max(peaks.values()):.0f} GFLOP/s with {torch.get_num_threads()} thread(s)")
    return 0


def _sim(args) -> int:
    sim.run(args.sizes, steps=args.steps, rounds=args.rounds, every=args.every, json_path=args.json,
            picture=args.picture, skip_fidelity=args.no_fidelity)
    return 0


def register(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bench", metavar="{runtime,scan,train,prefill,roofline,ros,sim}")
    p = sub.add_parser("runtime", help="RoboSSM vs ICRT prefill and control-step latency (paper Fig. 10)")
    p.add_argument("--prompt-demos", type=_int_list, default=[1, 2, 4, 8, 16, 32],
                   help="comma-separated prompt sizes N (demonstrations)")
    p.add_argument("--steps", type=_positive, default=200, help="control steps after each prefill")
    p.add_argument("--demo-len", type=_positive, default=200, help="steps per prompt demonstration")
    p.add_argument("--json", metavar="PATH", help="write the rows as a JSON list")
    p.add_argument("--threads", type=_positive, help="torch threads (default: torch's)")
    p.add_argument("--preset", default="paper", choices=["paper", "cpu", "tiny"], help="model size")
    p.add_argument("--image-size", type=_positive, help="camera image size (default: the preset's)")
    p.add_argument("--no-compile", dest="compile", action="store_false",
                   help="run RoboSSM's whole-sequence scan eagerly (default: torch.compile'd, warmed up first)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_runtime)

    s = sub.add_parser("scan", help="Longhorn whole-sequence paths: blockwise (eager/compiled) vs chunked")
    s.add_argument("--infer-steps", type=_positive, default=6400, help="sequence length for the prefill timing")
    s.add_argument("--train-steps", type=_positive, default=750, help="sequence length for forward+backward")
    s.add_argument("--train-batch", type=_positive, default=4)
    s.add_argument("--d-inner", type=_positive, default=1024)
    s.add_argument("--d-state", type=_positive, default=16)
    s.add_argument("--threads", type=_positive)
    s.add_argument("--json", metavar="PATH")
    s.add_argument("--no-compile", dest="compile", action="store_false", help="skip the torch.compile'd variant")
    s.set_defaults(func=_scan)

    t = sub.add_parser("train", help="one optimiser step of the trainer, split into its parts: today's "
                                     "end-to-end path vs frozen-encoder features + fused scan")
    t.add_argument("--models", nargs="+", choices=["robossm", "icrt"], default=["robossm", "icrt"])
    t.add_argument("--configs", nargs="+", choices=["cpu", "paper"], default=["cpu", "paper"],
                   help="cpu: d_model 256, 64 px; paper: d_model 512, 128 px")
    t.add_argument("--threads", type=_positive, default=2, help="torch (and numba) threads (default 2)")
    t.add_argument("--reps", type=_positive, default=3, help="timed steps of the fast path (median)")
    t.add_argument("--baseline-reps", type=_positive, default=1, help="timed steps of the slower paths")
    t.add_argument("--end-to-end-fused", action="store_true",
                   help="also time the end-to-end step with the fused scan (slow: the CNNs dominate it)")
    t.add_argument("--demo-len", type=_positive, default=192,
                   help="steps per demo; a sample is 2 prompt demos + 1 query (192 -> T = 576)")
    t.add_argument("--bags", default=None, help="real demo bags (default: synthetic demos written as bags)")
    t.add_argument("--json", metavar="PATH", help="write the rows as a JSON list")
    t.set_defaults(func=_train)

    f = sub.add_parser("prefill", help="a fresh process's first prompt prefill vs a warm one, per scan path")
    f.add_argument("--checkpoint", default="pretrained:robossm_libero_object")
    f.add_argument("--paths", nargs="+", choices=["blockwise", "blockwise+compile", "fused", "fused+warm_up"],
                   default=["blockwise", "blockwise+compile", "fused", "fused+warm_up"])
    f.add_argument("--demos", type=_positive, default=32)
    f.add_argument("--demo-len", type=_positive, default=136, help="steps per demo (136: the cream-cheese demos' mean)")
    f.add_argument("--reps", type=_positive, default=2, help="warm prefills after the first (median)")
    f.add_argument("--threads", type=_positive, default=2)
    f.add_argument("--cold-numba", action="store_true", help="also start from an empty numba cache (first install)")
    f.add_argument("--json", metavar="PATH")
    f.set_defaults(func=_prefill)

    r = sub.add_parser("roofline", help="measured sgemm peak of this machine")
    r.add_argument("--threads", type=_positive)
    r.set_defaults(func=_roofline)

    m = sub.add_parser("sim", help="LIBERO step, render and physics time under render detail full vs fast, "
                                   "and fast's pixel difference from full on the same states")
    m.add_argument("--sizes", type=_int_list, default=[64, 128], help="camera image sizes")
    m.add_argument("--steps", type=_positive, default=10, help="timed steps per env per round and phase")
    m.add_argument("--rounds", type=_positive, default=4, help="interleaved rounds over the envs")
    m.add_argument("--every", type=_positive, default=6, help="fidelity: compare the state every N expert steps")
    m.add_argument("--no-fidelity", action="store_true", help="speed rows only")
    m.add_argument("--json", metavar="PATH", help="write the rows as JSON")
    m.add_argument("--picture", metavar="PNG", help="write full | fast | difference x8 of a few compared frames")
    m.set_defaults(func=_sim)

    ros_latency.register(sub.add_parser("ros", help="prompt prefill from bags and DDS observation-to-action latency"))
