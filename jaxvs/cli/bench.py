"""``jaxvs bench``: throughput against the NumPy + filterpy baseline."""

from __future__ import annotations


from ._common import CLIError


def cmd_bench(args) -> int:
    from .. import bench

    try:
        bench.run(args.device, args.out, batches=args.batches, steps=args.steps, baseline=not args.no_baseline,
                  tuning=not args.no_tuning)
    except (ValueError, ImportError) as exc:
        raise CLIError(str(exc)) from exc
    return 0
