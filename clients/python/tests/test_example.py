"""The DAgger example runs against the server, and what it says it spent is what the ledger holds."""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys
from typing import Callable

import stagger_client

EXAMPLE = pathlib.Path(__file__).resolve().parent.parent / "examples" / "dagger_cartpole.py"


def test_the_dagger_example_runs_and_spends_what_it_reports(url: str, account: Callable[..., str]) -> None:
    key = account()
    r = subprocess.run(
        [sys.executable, str(EXAMPLE), "--iterations", "4", "--steps", "100"],
        env={**os.environ, "STAGGER_URL": url, "STAGGER_API_KEY": key},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, f"{r.stdout}\n{r.stderr}"
    lines = re.findall(r"^iteration (\d+): return (\d+), (\d+) states bought, spent (\d+)$", r.stdout, re.M)
    assert [int(i) for i, *_ in lines] == [0, 1, 2, 3], r.stdout
    bought = [int(b) for _, _, b, _ in lines]
    assert bought == sorted(bought) and all(b <= 100 * (i + 1) for i, b in enumerate(bought))
    spent = int(lines[-1][3])
    assert spent == bought[-1]  # one credit per interactive state
    with stagger_client.connect(url, key) as client:
        usage = client.usage()
    assert usage.spent == usage.interactive_count == spent
