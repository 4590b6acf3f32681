"""The validation report for people: a terminal table, or one JSON object."""

from __future__ import annotations

import json

from mpvbench.validate.run import METADATA_SUFFIX, ValidationReport

__all__ = ["format_table", "format_json", "system_line"]

#: periods and examples shown per system and check on the terminal
SHOWN = 3


def format_json(report: ValidationReport) -> str:
    """The report as one JSON object (``mpvbench validate --json``)."""
    return json.dumps(report.to_dict(), default=str)


def _t(iso: str) -> str:
    """An ISO-8601 UTC stamp as ``YYYY-MM-DD HH:MM:SS UTC``."""
    return iso[:19].replace("T", " ") + " UTC"


def _kwh(wh: float | None) -> str:
    return "-" if wh is None else f"{wh / 1000.0:,.2f} kWh"


def system_line(sid: str, summary: dict) -> list[str]:
    """One line a user can trust at a glance, then a warning line per doubt.

    ``summary`` is ``report.systems[sid]["summary"]``: readings, what ingest rejected, energy
    from power and from the counter, the share of readings in doubt and the warnings.
    """
    parts = [f"{summary['readings']:,} readings"]
    q, d = summary["quarantined"], summary["duplicates"]
    parts.append(
        f"{summary['rejected_share']:.1%} rejected at ingest ({q:,} quarantined, "
        f"{d:,} exact duplicates)"
    )
    power, counter = summary.get("power_wh"), summary.get("counter_wh")
    if counter is None:
        parts.append(f"energy {_kwh(summary.get('power_all_wh'))} from power (no counter)")
    else:
        diff = summary.get("mismatch_share")
        parts.append(
            f"energy {_kwh(power)} from power, {_kwh(counter)} from the counter"
            + (f" ({diff:+.1%})" if diff is not None else "")
        )
    doubted = summary["doubted_share"]
    by = ", ".join(summary.get("doubted_by") or ())
    parts.append(f"{doubted:.1%} of readings in doubt" + (f" ({by})" if by else ""))
    out = [f"{sid}: " + "; ".join(parts)]
    out.extend(f"  WARNING {sid}: {w}" for w in summary.get("warnings", ()))
    return out


def format_table(report: ValidationReport) -> str:
    """A readable summary: schema errors first, then per system and check the findings (times
    in UTC), the metadata findings, and one line per system."""
    out = [f"validation {report.validation_id} (times in UTC)"]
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
        f"{'system':<12} {'check':<18} {'severity':<8} {'flagged':>9} {'share':>7} "
        f"{'periods':>7}  first .. last"
    )
    out.append(header)
    out.append("-" * len(header))
    pad = " " * 12
    findings = []
    for sid, entry in report.systems.items():
        found = False
        for check, c in entry["checks"].items():
            if not c.get("n_flagged"):
                continue
            if c.get("metadata"):
                text = c["detail"].replace(METADATA_SUFFIX, "")
                findings.append(f"  {sid}: {check}: {text}")
                continue
            found = True
            periods = c["periods"]
            span = f"{_t(periods[0]['start'])} .. {_t(periods[-1]['end'])}" if periods else ""
            out.append(
                f"{sid:<12} {check:<18} {c.get('severity', 'warning'):<8} {c['n_flagged']:>9} "
                f"{c['share']:>7.1%} {c['n_periods']:>7}  {span}"
            )
            for p in periods[:SHOWN]:
                out.append(f"{pad}  {_t(p['start'])} .. {_t(p['end'])} ({p['n_readings']})")
            if c["n_periods"] > SHOWN:
                out.append(f"{pad}  ... {c['n_periods'] - SHOWN} more periods")
            if check in ("inverted_sign", "energy_mismatch", "counter_reset", "clipping"):
                out.append(f"{pad}  {c['detail']}")
            else:
                ex = "; ".join(
                    f"{_t(e['ts'])} p_w={e['p_w']:g}"
                    + (f" temp_c={e['temp_c']:g}" if "temp_c" in e else "")
                    for e in c["examples"]
                )
                out.append(f"{pad}  e.g. {ex}")
        if not found:
            out.append(f"{sid:<12} {'(no findings)':<18}")
        for note in entry.get("notes", {}).values():
            if isinstance(note, str):
                out.append(f"{pad} note: {note}")
    if findings:
        out.append("")
        out.append(
            "metadata findings (about the systems' metadata; the readings are not in doubt):"
        )
        out.extend(findings)
    lines = [
        line
        for sid, entry in report.systems.items()
        if "summary" in entry
        for line in system_line(sid, entry["summary"])
    ]
    if lines:
        out.append("")
        out.append("per system:")
        out.extend(lines)
    out.append("")
    n = 0 if report.flags is None else len(report.flags)
    where = "written to the flags table" if report.written else "not written"
    out.append(
        f"{n} flagged periods ({where}); " + ("ok" if report.ok else "schema errors: exit 1")
    )
    return "\n".join(out)
