"""Range-image presets: names, sources, the choice from a scan, and the values the references fix."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from lprbench.data.types import FORMATS, Scan
from lprbench.errors import UsageError
from lprbench.sensors import get_sensor
from lprbench.views.presets import PRESETS, preset_for, preset_name_for
from lprbench.views.range_image import preset


def test_names_and_sources():
    assert set(PRESETS) == {f + s for f in FORMATS for s in ("", "-accumulated")}
    released = {n for n, c in PRESETS.items() if c.source == "released"}
    assert released == {"helipr-ouster", "mulran"}
    for name, config in PRESETS.items():
        assert config.name == name
        json.dumps(dataclasses.asdict(config))  # recordable beside results
        if name.endswith("-accumulated"):
            assert config.mode == "angle"
    with pytest.raises(UsageError, match="helipr-ouster"):
        preset("ouster")


def test_released_values():
    o, m = preset("helipr-ouster"), preset("mulran")
    assert (o.mode, o.raster_rows, o.rows, o.resize, o.width, o.max_range) == ("ring", 128, 126, "area", 1022, 200.0)
    assert (o.intensity_field, o.intensity_high) == ("reflectivity", None)
    assert (m.mode, m.raster_rows, m.rows, m.resize, m.max_range) == ("ring", 64, 126, "linear", 120.0)
    assert (m.intensity_field, m.intensity_low, m.intensity_high) == ("intensity", 0.0, 4096.0)
    for c in (o, m):
        assert (c.normal_k, c.normal_max_distance, c.channels) == (15, 15.0, ("reflectivity", "range", "normal"))


def test_accumulated_presets_use_the_sensor_fov():
    for fmt, sensor in (("helipr-ouster", "os2-128"), ("helipr-velodyne", "vlp-16"), ("mulran", "os1-64"),
                        ("nclt", "hdl-32e")):
        c, s = preset(fmt + "-accumulated"), get_sensor(sensor)
        assert (c.fov_up_deg, c.fov_down_deg) == (s.fov_up, s.fov_down)
        assert c.rows == 126 and c.source == "lprbench"
    assert preset("helipr-velodyne").flip_rows and preset("nclt").flip_rows and preset("nclt").intensity_invert


def test_choice_from_scan():
    xyz = np.zeros((1, 3), np.float32)
    assert preset_name_for(Scan(xyz, format="mulran")) == "mulran"
    assert preset_for(Scan(xyz, format="nclt", accumulated=True)).name == "nclt-accumulated"
    with pytest.raises(UsageError, match="format"):
        preset_for(Scan(xyz))
