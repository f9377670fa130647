"""The report sections of a sweep record (`manifest.json`, written by
`droopdesign.report.sweep`)."""

from __future__ import annotations

from droopdesign.report.blocks import (
    Block,
    Run,
    Section,
    Text,
    _config_blocks,
    _is_num,
    _safe,
    generic_blocks,
)

# ---------------------------------------------------------------------------------------------
# sweep


def _sweep_sections(run: Run, seen: dict[str, str], sink: list, notes: list) -> list[Section]:
    d = run.data or {}
    out = []
    if "config" in d or "version" in d:
        out.append(_safe("Config and version", lambda: _config_blocks(d, run, seen), notes))

    def summary() -> list[Block]:
        chunks = [p for p in run.extra_files if p.suffix == ".parquet"]
        blocks: list[Block] = []
        total = d.get("n_chunks")
        if _is_num(total):
            done = "complete" if d.get("complete") else "in progress or interrupted"
            blocks.append(
                Text(f"{len(chunks)} of {int(total)} chunk files present; sweep {done}.", "note")
            )
        rest = {k: v for k, v in d.items() if k not in ("config", "version")}
        return blocks + generic_blocks(rest)

    att = run.attachments.get("summary.json")
    if att is not None:
        out.append(_safe("Sweep summary", lambda: generic_blocks(att, "summary"), notes))
    out.append(_safe("Sweep manifest", summary, notes))
    return out
