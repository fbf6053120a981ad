"""The sensor size of a Prophesee RAW or DAT file whose header states none, found as OpenEB finds it.

Metavision writes ``format EVT3;height=720;width=1280`` (and ``geometry 1280x720``), but older
software wrote neither, and files cut by other tools lose those lines: the 2020 expelliarmus samples
say only ``plugin_name hal_plugin_gen41_evk3`` and ``system_ID 48``. OpenEB then falls back on the
system ID: ``PseeRawFileHeader::check_header`` in prophesee-ai/openeb
``hal_psee_plugins/src/boards/rawfile/psee_raw_file_header.cpp`` maps each ``system_ID`` to a sensor
and a format with its geometry (``system_id_map``; the numbers are the ``SystemId`` enum of
``hal_psee_plugins/include/devices/utils/device_system_id.h``), and only when the header's
integrator is Prophesee (or absent, an old file): another integrator's IDs mean other cameras.
Beyond that table (what OpenEB itself would refuse), evproc reads the sensor the header names:
``sensor_name`` / ``sensor_generation`` (written by the same class's ``set_sensor_info``; a
generation 4.2 is the IMX636), and the ``plugin_name`` of OpenEB 2-3's RAW plugins (``plugins_map``
of its ``raw_constants.h``: gen3/gen31 640x480, gen4/gen41 1280x720). Sensor sizes not in the
system-ID table come from OpenEB's own device code: IMX636 and IMX646 ``EVT3;height=720;width=1280``
(the V4L2 device builder's ``supported_sensors``), GenX320 320x320
(``hal_psee_plugins/src/devices/genx320/genx320_cx3_tz_device.cpp``, ``get_output_format``).

DAT files carry ``% Width`` / ``% Height`` since Metavision; the older ATIS-era files (Chronocam
software, type ``N9Chronocam7Event2dE`` in the first line, e.g. the N-CARS data set) carry neither
and are 304x240: neuromorphic-paris/command_line_tools ``source/dat.hpp`` (``read_header``) falls
back to 304x240 the same way. Where fields disagree the file is refused rather than guessed.
"""

from __future__ import annotations

from evproc.errors import DecodeError

VGA = (640, 480)
HD = (1280, 720)

SYSTEM_ID_GEOMETRY: dict[int, tuple[str, tuple[int, int]]] = {
    # system_ID: (OpenEB SystemId name, (width, height)), exactly the entries of system_id_map.
    0x15: ("SYSTEM_CCAM3_GEN3", VGA),
    0x1C: ("SYSTEM_CCAM3_GEN31", VGA),
    0x1A: ("SYSTEM_CCAM3_GEN4", HD),
    0x17: ("SYSTEM_CCAM4_GEN3", VGA),
    0x97: ("SYSTEM_CCAM4_GEN3_EVK", VGA),
    0x19: ("SYSTEM_CCAM4_GEN3_REV_B", VGA),
    0x99: ("SYSTEM_CCAM4_GEN3_REV_B_EVK", VGA),
    0x1D: ("SYSTEM_CCAM4_GEN3_REV_B_EVK_BRIDGE", VGA),
    0x23: ("SYSTEM_CCAM5_GEN31", VGA),
    0x1E: ("SYSTEM_CCAM5_GEN4", HD),
    0x2E: ("SYSTEM_CCAM5_GEN4_FIXED_FRAME", HD),
    0x21: ("SYSTEM_VISIONCAM_GEN3", VGA),
    0xA1: ("SYSTEM_VISIONCAM_GEN3_EVK", VGA),
    0x22: ("SYSTEM_VISIONCAM_GEN31", VGA),
    0xA2: ("SYSTEM_VISIONCAM_GEN31_EVK", VGA),
    0x29: ("SYSTEM_EVK2_GEN31", VGA),
    0x1F: ("SYSTEM_EVK2_GEN4", HD),
    0x27: ("SYSTEM_EVK2_GEN41", HD),
    0x28: ("SYSTEM_EVK3_GEN31_EVT3", VGA),
    0x30: ("SYSTEM_EVK3_GEN41", HD),
    0x32: ("SYSTEM_EVK2_IMX636", HD),
    0x31: ("SYSTEM_EVK3_IMX636", HD),
}

SENSOR_NAME_GEOMETRY: dict[str, tuple[int, int]] = {
    "gen3.0": VGA, "gen3.1": VGA, "gen4.0": HD, "gen4.1": HD,
    "imx636": HD, "imx646": HD, "genx320": (320, 320), "genx320mp": (320, 320),
}
"""``sensor_name`` (lower case) -> (width, height), px."""

SENSOR_GENERATION_GEOMETRY: dict[str, tuple[int, int]] = {
    "3.0": VGA, "3.1": VGA, "4.0": HD, "4.1": HD, "4.2": HD, "320.0": (320, 320), "320.1": (320, 320),
}
"""``sensor_generation`` (major.minor) -> (width, height), px."""

PLUGIN_GEOMETRY: dict[str, tuple[int, int]] = {
    "hal_plugin_gen3_fx3": VGA, "hal_plugin_gen31_fx3": VGA, "hal_plugin_gen31_evk2": VGA,
    "hal_plugin_gen31_evk3": VGA, "hal_plugin_gen4_fx3": HD, "hal_plugin_gen4_evk2": HD,
    "hal_plugin_gen41_evk2": HD, "hal_plugin_gen41_evk3": HD,
}
"""``plugin_name`` -> (width, height), px (OpenEB ``plugins_map``)."""

DAT_EVENT_TYPE_GEOMETRY: dict[str, tuple[str, tuple[int, int]]] = {
    "chronocam": ("ATIS", (304, 240)),
}
"""A word in a DAT header's ``% Data file containing <type> events.`` line -> (camera, size)."""

_PROPHESEE = "prophesee"


def _system_id(entries: dict[str, str]) -> int | None:
    text = entries.get("system_ID", "").strip()
    try:
        return int(text, 0) if text.lower().startswith("0x") else int(text)
    except ValueError:
        return None


def _integrator_is_prophesee(entries: dict[str, str]) -> bool:
    names = [entries.get(k, "").strip().lower()
             for k in ("integrator_name", "camera_integrator_name", "plugin_integrator_name")]
    return all(name in ("", _PROPHESEE) for name in names)


def infer_geometry(entries: dict[str, str]) -> tuple[int, int, str] | None:
    """``(width, height, source)`` from what a header without geometry lines says, or None.

    ``source`` names the field, e.g. ``"inferred from system_ID 48 (SYSTEM_EVK3_GEN41)"``.
    DecodeError if two fields name different sizes (a forged or mixed-up header)."""
    found: list[tuple[tuple[int, int], str]] = []
    system_id = _system_id(entries)
    if system_id in SYSTEM_ID_GEOMETRY and _integrator_is_prophesee(entries):
        name, size = SYSTEM_ID_GEOMETRY[system_id]
        found.append((size, f"system_ID {entries['system_ID'].strip()} ({name})"))
    sensor = entries.get("sensor_name", "").strip()
    if sensor.lower() in SENSOR_NAME_GEOMETRY:
        found.append((SENSOR_NAME_GEOMETRY[sensor.lower()], f"sensor_name {sensor}"))
    generation = entries.get("sensor_generation", "").strip()
    if generation in SENSOR_GENERATION_GEOMETRY:
        found.append((SENSOR_GENERATION_GEOMETRY[generation], f"sensor_generation {generation}"))
    plugin = entries.get("plugin_name", "").strip()
    if plugin in PLUGIN_GEOMETRY:
        found.append((PLUGIN_GEOMETRY[plugin], f"plugin_name {plugin}"))
    if "Version" in entries and "Data" in entries:  # a DAT file's first line: "% Data file containing T events."
        for word, (camera, size) in DAT_EVENT_TYPE_GEOMETRY.items():
            if word in entries["Data"].lower():
                found.append((size, f"DAT event type {entries['Data'].split()[-2]} ({camera})"))
    if not found:
        return None
    sizes = {size for size, _ in found}
    if len(sizes) > 1:
        raise DecodeError("header fields disagree on the sensor geometry: "
                          + ", ".join(f"{why} -> {w}x{h}" for (w, h), why in found) + "; pass --geometry WxH")
    (width, height), why = found[0]
    return width, height, f"inferred from {why}"
