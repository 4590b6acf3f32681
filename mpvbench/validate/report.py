"""The validation report for people: a terminal table, or one JSON object."""

from __future__ import annotations

import json

from mpvbench.validate.run import ValidationReport

__all__ = ["format_table", "format_json"]

#: periods and examples shown per system and check on the terminal
SHOWN = 3


def format_json(report: ValidationReport) -> str:
    """The report as one JSON object (``mpvbench validate --json``)."""
    return json.dumps(report.to_dict(), default=str)


def _t(iso: str) -> str:
    return iso[:19].replace("T", " ")


def format_table(report: ValidationReport) -> str:
    """A readable summary: schema errors first, then per system and check the findings."""
    out = [f"validation {report.validation_id}"]
    tables = ", ".join(f"{t} ({i['rows']} rows)" for t, i in report.tables.items() if i["files"])
    out.append(f"schemas checked: {tables or 'no tables'}")
    if report.schema_errors:
        out.append(f"SCHEMA ERRORS ({len(report.schema_errors)}):")
        for e in report.schema_errors:
            out.append(f"  error: {e['message']}")
    else:
        out.append("schemas: ok")
    for line in report.repaired:
        out.append(f"repaired: {line}")
    out.append("")
    if report.skipped:
        out.append(report.skipped)
    header = (
        f"{'system':<12} {'check':<22} {'flagged':>9} {'share':>7} {'periods':>7}  first .. last"
    )
    out.append(header)
    out.append("-" * len(header))
    for sid, entry in report.systems.items():
        found = False
        for check, c in entry["checks"].items():
            if not c.get("n_flagged"):
                continue
            found = True
            periods = c["periods"]
            span = f"{_t(periods[0]['start'])} .. {_t(periods[-1]['end'])}" if periods else ""
            out.append(
                f"{sid:<12} {check:<22} {c['n_flagged']:>9} {c['share']:>7.1%} "
                f"{c['n_periods']:>7}  {span}"
            )
            for p in periods[:SHOWN]:
                out.append(f"{'':<36}  {_t(p['start'])} .. {_t(p['end'])} ({p['n_readings']})")
            if c["n_periods"] > SHOWN:
                out.append(f"{'':<36}  ... {c['n_periods'] - SHOWN} more periods")
            if check in ("orientation_mismatch", "rating_mismatch"):
                out.append(f"{'':<36}  {c['detail']}")
            else:
                ex = "; ".join(
                    f"{_t(e['ts'])} p_w={e['p_w']:g}"
                    + (f" temp_c={e['temp_c']:g}" if "temp_c" in e else "")
                    for e in c["examples"]
                )
                out.append(f"{'':<36}  e.g. {ex}")
        if not found:
            out.append(f"{sid:<12} {'(no findings)':<22} {0:>9} {0:>7.1%} {0:>7}")
        for note in entry.get("notes", {}).values():
            if isinstance(note, str):
                out.append(f"{'':<12} note: {note}")
    out.append("")
    n = 0 if report.flags is None else len(report.flags)
    where = "written to the flags table" if report.written else "not written"
    out.append(
        f"{n} flagged periods ({where}); " + ("ok" if report.ok else "schema errors: exit 1")
    )
    return "\n".join(out)
