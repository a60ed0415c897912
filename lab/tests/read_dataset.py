"""Reads a run directory's dataset export the way users do and checks it against what the learner
recorded: dataset.parquet with pandas and with Hugging Face datasets (Dataset.from_parquet), and
dataset.jsonl with datasets' JSON loader. Prints 'ok ROWS' when every check passes.

Usage: read_dataset.py RUN_DIR CACHE_DIR
"""

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import datasets

COLUMNS = [
    "run_id", "request", "idempotency_key", "index", "kind", "unit_cost", "t", "episode", "round",
    "split", "state", "action",
]


def check(cond, what):
    if not cond:
        sys.exit(f"read_dataset: {what}")


def same_action(a, b):
    return np.array_equal(np.asarray(a, dtype=np.float32), np.asarray(b, dtype=np.float32))


def main():
    run_dir, cache = Path(sys.argv[1]), sys.argv[2]
    rows = [json.loads(line) for line in (run_dir / "dataset.jsonl").read_text().splitlines()]
    labels = [json.loads(line) for line in (run_dir / "labels.jsonl").read_text().splitlines()]
    summary = json.loads((run_dir / "summary.json").read_text())
    check(len(rows) > 0, "dataset.jsonl is empty")

    frame = pd.read_parquet(run_dir / "dataset.parquet")
    check(list(frame.columns) == COLUMNS, f"parquet columns {list(frame.columns)}")
    check(len(frame) == len(rows), f"parquet has {len(frame)} rows, jsonl {len(rows)}")
    check(str(frame["state"].iloc[0].dtype) == "float32", "states are float32")
    for i, (r, p) in enumerate(zip(rows, frame.to_dict("records"))):
        for col in ["run_id", "request", "idempotency_key", "index", "kind", "unit_cost", "t",
                    "episode", "round", "split"]:
            check(r[col] == p[col], f"row {i} {col}: jsonl {r[col]}, parquet {p[col]}")
        check(np.array_equal(np.asarray(r["state"], dtype=np.float32), p["state"]), f"row {i} state")
        check(same_action(r["action"], p["action"]), f"row {i} action")

    # Every bought state is a row, and the rows cost what the run paid.
    tally = summary["tally"]
    check(len(rows) == tally["offline"] + tally["interactive"], "one row per bought state")
    check(sum(r["unit_cost"] for r in rows) == summary["cost"], "rows cost what the run paid")
    check(sum(r["kind"] == "offline" for r in rows) == tally["offline"], "offline rows")

    # The train rows are the labels the policy was trained on, in order.
    train = [r for r in rows if r["split"] == "train"]
    check(len(train) == len(labels), f"{len(train)} train rows, {len(labels)} labels")
    for i, (r, l) in enumerate(zip(train, labels)):
        for col in ["kind", "t", "episode"]:
            check(r[col] == l[col], f"train row {i} {col}")
        check(r["state"] == l["state"], f"train row {i} state")
        check(same_action(r["action"], l["action"]), f"train row {i} action")

    hf = datasets.Dataset.from_parquet(str(run_dir / "dataset.parquet"), cache_dir=cache)
    check(hf.column_names == COLUMNS, f"datasets columns {hf.column_names}")
    check(hf.num_rows == len(rows), "datasets row count")
    check(hf.features["state"].feature.dtype == "float32", f"features {hf.features}")
    for i, (r, h) in enumerate(zip(rows, hf)):
        check(r["request"] == h["request"] and r["kind"] == h["kind"], f"datasets row {i}")
        check(np.array_equal(np.asarray(r["state"], dtype=np.float32),
                             np.asarray(h["state"], dtype=np.float32)), f"datasets row {i} state")
        check(same_action(r["action"], h["action"]), f"datasets row {i} action")

    js = datasets.load_dataset("json", data_files=str(run_dir / "dataset.jsonl"), split="train",
                               cache_dir=cache)
    check(js.column_names == COLUMNS, f"json columns {js.column_names}")
    check(js.num_rows == len(rows), "json row count")
    for i, (r, h) in enumerate(zip(rows, js)):
        check(r == h, f"json row {i}: {r} != {h}")
    print(f"ok {len(rows)}")


main()
