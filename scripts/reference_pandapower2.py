"""Reference voltages of the six SimBench LV grids from pandapower 2.x, which applies every tap.

pandapower >= 3 ignores a transformer tap unless ``tap_changer_type`` is set, and simbench's
converter leaves it empty; pandapower 2.14 applies ``tap_pos`` as SimBench intends. This script
computes, with pandapower 2.14 and simbench 1.5 (the versions the paper's published code pins),
one static power flow per grid (SimBench's own static load and generation values) and writes the
bus voltages to ``tests/simulate/data/pandapower2_simbench_lv.json``, the witness of
``tests/simulate/test_taps.py``. Run it in a separate environment, never from the package::

    python -m venv /tmp/pp2 && /tmp/pp2/bin/pip install "pandapower==2.14.5" "simbench==1.5.3" \\
        "numpy<2" "pandas==2.2.0" "scipy<1.14"
    /tmp/pp2/bin/python scripts/reference_pandapower2.py
"""

from __future__ import annotations

import json
import sys
import warnings
from importlib import metadata
from pathlib import Path

OUT = (
    Path(__file__).resolve().parents[1]
    / "tests"
    / "simulate"
    / "data"
    / "pandapower2_simbench_lv.json"
)
GRIDS = ("rural1", "rural2", "rural3", "semiurb4", "semiurb5", "urban6")


def main() -> None:
    warnings.simplefilter("ignore")
    import pandapower as pp
    import simbench as sb

    if int(pp.__version__.split(".")[0]) >= 3:
        sys.exit("run this with pandapower 2.x (see the module docstring)")
    out = {
        "pandapower": metadata.version("pandapower"),
        "simbench": metadata.version("simbench"),
        "power_flow": "runpp(algorithm='nr', calculate_voltage_angles=True, init='dc', "
        "tolerance_mva=1e-10), SimBench static p_mw/q_mvar of loads, sgens and storages",
        "grids": {},
    }
    for grid in GRIDS:
        code = f"1-LV-{grid}--2-sw"
        net = sb.get_simbench_net(code)
        pp.runpp(net, algorithm="nr", calculate_voltage_angles=True, init="dc", tolerance_mva=1e-10)
        out["grids"][code] = {
            "tap_pos": float(net.trafo.tap_pos.iloc[0]),
            "bus": [int(b) for b in net.res_bus.index],
            "vm_pu": [round(float(v), 12) for v in net.res_bus.vm_pu],
            "trafo_loading_percent": round(float(net.res_trafo.loading_percent.iloc[0]), 9),
        }
        print(
            code,
            "tap",
            net.trafo.tap_pos.iloc[0],
            "mean LV vm_pu",
            round(float(net.res_bus.vm_pu[net.bus.vn_kv < 1].mean()), 6),
        )
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    print("wrote", OUT)


if __name__ == "__main__":
    main()
