"""The synthetic fleet: two sites and the balcony PV systems the sample generator simulates.

Every number here is a plausible German balcony installation in spring; none is taken from a
real system. Azimuths use pvlib's convention (180 = south, 90 = east).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Site:
    """A location shared by several systems (they see the same clouds)."""

    site_id: str
    latitude_deg: float
    longitude_deg: float
    timezone: str
    altitude_m: float
    #: short prefix of the MPVBench-style site metadata file (``00_<abbrev>_mpv_metadata.md``)
    abbrev: str


@dataclass(frozen=True)
class SystemSpec:
    """One simulated balcony PV system and the meter that logs it.

    Attributes
    ----------
    system_id : str
        Identifier, also the folder name of its logs (wide-CSV systems: the column name).
    site : str
        Site id.
    fmt : str
        Raw format written: ``mpvbench``, ``mystrom-json``, ``mystrom-csv``, ``shelly-gen1``,
        ``shelly-gen2``, ``tasmota``, ``homeassistant``.
    sampling_s : int
        Logging period [s]; a multiple of the 10 s simulation step (wide CSV: 900 s means).
    tilt_deg, azimuth_deg : float
        True orientation used by the physics [deg], pvlib convention.
    module_count, module_wp : int, float
        Number of modules and their STC rating [W].
    ac_power_w : float
        Microinverter AC rating [W]; the AC power clips there.
    lag_s : float
        Delay of the site's cloud field at this system [s] (advection over the site).
    standby_w : tuple of float
        Night power range [W] (generation positive; a microinverter draws a little).
    invert_power : bool
        What ``systems.toml`` says: the meter's sign is to be flipped at ingest.
    meter_sign : int
        +1 where the meter counts generation positive, -1 where it counts it negative (a plug
        that measures consumption, with a PV inverter behind it: Shelly Plus Plug S ``apower``
        negative, generation on ``ret_aenergy``).
    writer : str
        The writer of its logs when it differs from the format's (``shelly-plusplug-polled``:
        bare ``Switch.GetStatus`` responses of a curl loop; ``shelly-plusplug-collector``: RPC
        responses with a collector's ``ts``).
    cases : tuple of str
        Further injected cases: ``decommissioned``; ``hard_limit`` (the inverter holds its
        rating exactly and the whole-watt meter logs it as one value); ``counter_reset`` (the
        plug reboots and its counter restarts); ``energy_mismatch`` (the power channel reads
        low for a day while the counter stays right).
    """

    system_id: str
    site: str
    fmt: str
    sampling_s: int
    tilt_deg: float
    azimuth_deg: float
    module_count: int
    module_model: str
    module_wp: float
    inverter_model: str
    ac_power_w: float
    meter_model: str
    lag_s: float = 0.0
    standby_w: tuple[float, float] = (0.0, 0.0)
    invert_power: bool = False
    gamma_pdc: float = -0.0035  # power temperature coefficient [1/K]
    meter_sign: int = 1
    writer: str = ""
    cases: tuple[str, ...] = ()


SITES: dict[str, Site] = {
    "pforzheim": Site("pforzheim", 48.8922, 8.6946, "Europe/Berlin", 260.0, "pf"),
    "karlsruhe": Site("karlsruhe", 49.0069, 8.4037, "Europe/Berlin", 115.0, "ka"),
}

_TRINA = "Trina Vertex S+ TSM-410NEG9R.28"

SYSTEMS: tuple[SystemSpec, ...] = (
    SystemSpec("3a", "pforzheim", "mpvbench", 900, 35.0, 180.0, 2, _TRINA, 410.0,
               "Hoymiles HMS-600-2T", 600.0, "myStrom WiFi Switch", lag_s=0.0),
    SystemSpec("3b", "pforzheim", "mpvbench", 900, 30.0, 225.0, 2, _TRINA, 410.0,
               "Hoymiles HMS-800-2T", 800.0, "myStrom WiFi Switch", lag_s=20.0),
    SystemSpec("pf-mystrom", "pforzheim", "mystrom-json", 30, 70.0, 160.0, 2,
               "LONGi Hi-MO 6 LR5-54HTH-430M", 430.0, "Hoymiles HMS-800-2T", 800.0,
               "myStrom WiFi Switch", lag_s=90.0),
    SystemSpec("pf-shelly1", "pforzheim", "shelly-gen1", 60, 20.0, 95.0, 2,
               "JA Solar JAM54D41-425/LB", 425.0, "APsystems EZ1-M", 800.0, "Shelly Plug S",
               lag_s=150.0, standby_w=(-0.5, 0.0), cases=("counter_reset", "energy_mismatch")),
    SystemSpec("pf-tasmota", "pforzheim", "tasmota", 60, 90.0, 200.0, 2,
               "Aiko Neostar 2P A440-MAH54Mw", 440.0, "Hoymiles HMS-600-2T", 600.0,
               "Nous A1T (Tasmota)", lag_s=120.0, cases=("decommissioned",)),
    SystemSpec("ka-shelly2", "karlsruhe", "shelly-gen2", 60, 35.0, 180.0, 4,
               "Trina Vertex S+ TSM-445NEG9R.28", 445.0, "Hoymiles HMS-1600-4T (800 W limit)", 800.0,
               "Shelly Plus 1PM", lag_s=0.0, standby_w=(-0.5, 0.0)),
    SystemSpec("ka-mystrom", "karlsruhe", "mystrom-csv", 10, 45.0, 135.0, 2,
               "Meyer Burger White 400", 400.0, "Hoymiles HMS-600-2T", 600.0,
               "myStrom WiFi Switch", lag_s=40.0),
    SystemSpec("ka-ha", "karlsruhe", "homeassistant", 30, 25.0, 250.0, 2, _TRINA, 410.0,
               "Anker SOLIX MI80", 800.0, "Shelly Plus Plug S (Home Assistant)", lag_s=70.0,
               invert_power=True, meter_sign=-1),
    # two 445 Wp modules on a 600 W inverter: it clips for hours on clear days, and the
    # whole-watt Tasmota meter logs the limit as one value
    SystemSpec("ka-tasmota", "karlsruhe", "tasmota", 60, 35.0, 185.0, 2,
               "Trina Vertex S+ TSM-445NEG9R.28", 445.0, "Hoymiles HMS-600-2T", 600.0,
               "Nous A1T (Tasmota)", lag_s=55.0, cases=("hard_limit",)),
    # a Shelly Plus Plug S polled by a curl loop every 30 s (bare Switch.GetStatus responses,
    # no stamp added: the device's own aenergy.minute_ts is the time); it measures the
    # inverter's feed-in as negative power, and systems.toml says invert_power = true
    SystemSpec("pf-plusplug", "pforzheim", "shelly-gen2", 30, 60.0, 200.0, 2,
               "JA Solar JAM54S30-415/MR", 415.0, "Growatt NEO 800M-X", 800.0,
               "Shelly Plus Plug S", lag_s=60.0, standby_w=(-0.5, 0.0), invert_power=True,
               meter_sign=-1, writer="shelly-plusplug-polled"),
    # the same kind of plug, logged by a collector that adds its own stamp, and nobody told
    # systems.toml that it counts generation as negative
    SystemSpec("ka-plusplug", "karlsruhe", "shelly-gen2", 60, 15.0, 170.0, 2,
               "Meyer Burger White 400", 400.0, "Deye SUN-M80G4", 800.0, "Shelly Plus Plug S",
               lag_s=30.0, standby_w=(-0.5, 0.0), meter_sign=-1,
               writer="shelly-plusplug-collector"),
)  # fmt: skip
