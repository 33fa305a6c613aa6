"""`probeless eval`: the paper's evaluation (methods x sequences), report with plots."""

from __future__ import annotations

from app.evaluation import main_eval


def run(args) -> int:
    return main_eval(args)
