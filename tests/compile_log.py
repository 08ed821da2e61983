"""Summarize a JAXVS_COMPILE_LOG directory (tests/conftest.py): compile
seconds per test and per test file, and the functions compiled most often.

Run: ``python tests/compile_log.py DIR [--top 40]``."""

import argparse
import collections
import json
from pathlib import Path


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dir")
    parser.add_argument("--top", type=int, default=40)
    args = parser.parse_args(argv)
    per_test, per_file, per_fun, count = (collections.defaultdict(float) for _ in range(4))
    traced = 0.0
    for path in Path(args.dir).glob("*.jsonl"):
        for line in path.read_text().splitlines():
            r = json.loads(line)
            if r["event"] == "jaxpr_trace_duration":
                traced += r["s"]
            if r["event"] != "backend_compile_duration":
                continue
            per_test[r["test"]] += r["s"]
            per_file[r["test"].split("::")[0]] += r["s"]
            per_fun[r["fun"]] += r["s"]
            count[r["fun"]] += 1
    total = sum(per_file.values())
    print(f"XLA compile (or cache read) seconds in the pytest processes: {total:.0f}; tracing to jaxprs: {traced:.0f}")
    for title, table in (("per file", per_file), ("per test", per_test), ("per function", per_fun)):
        print(f"\n{title}:")
        for name, s in sorted(table.items(), key=lambda kv: -kv[1])[:args.top]:
            extra = f"  x{count[name]:.0f}" if table is per_fun else ""
            print(f"  {s:8.1f} s  {name}{extra}")


if __name__ == "__main__":
    main()
