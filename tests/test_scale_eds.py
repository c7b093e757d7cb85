"""The shipped EDS files: canopen imports them and they hold the contract's objects."""

from __future__ import annotations

import canopen
import pytest

from drivers.scale.eds import PC6D_EDS, TRANSMITTER_EDS

NODE_ID = 5


@pytest.mark.parametrize("path", [TRANSMITTER_EDS, PC6D_EDS], ids=lambda p: p.name)
def test_eds_imports_with_the_pc6d_frame_layout(path):
    od = canopen.import_od(str(path), NODE_ID)
    assert od[0x1000].default == 0x00040191  # CiA 401, as the PC6D
    assert od[0x1017].default == 0  # heartbeat off by default
    assert od[0x1800][1].default == 0x180 + NODE_ID
    assert od[0x1400][1].default == 0x200 + NODE_ID
    assert od[0x1802][1].default == 0x380 + NODE_ID
    mapping = [od[0x1A00][i].default for i in range(1, od[0x1A00][0].default + 1)]
    # 32-bit weight, 16-bit status, 8-bit source, 8-bit zero: 8 bytes, no counter
    assert [entry & 0xFF for entry in mapping] == [32, 16, 8, 8]
    assert od[0x6403].data_type == canopen.objectdictionary.REAL32
    assert od.comments  # the source is named in [Comments]


def test_transmitter_eds_has_exactly_the_contract_objects():
    od = canopen.import_od(str(TRANSMITTER_EDS), NODE_ID)
    assert sorted({obj.index for obj in od.values()}) == [
        0x1000,
        0x1001,
        0x1017,
        0x1018,
        0x1400,
        0x1600,
        0x1800,
        0x1802,
        0x1A00,
        0x1A02,
        0x2100,
        0x2101,
        0x2102,
        0x2103,
        0x2104,
        0x2105,
        0x2106,
        0x2107,
        0x2108,
        0x2110,
        0x2111,
        0x6403,
    ]
    assert od[0x1800][2].default == 0xFF
    assert od[0x1800][5].default == 50
    assert od[0x2107].default == 2
    assert od[0x2111].access_type == "wo"
    assert [od[0x1A02][i].default for i in range(1, 5)] == [
        0x21040020,
        0x21010010,
        0x21020008,
        0x21050008,
    ]


def test_pc6d_eds_names_its_source_and_what_is_inferred():
    od = canopen.import_od(str(PC6D_EDS), NODE_ID)
    assert "PC6D" in od.comments
    assert "INFERRED" in od.comments
    assert od[0x1006].default == 50_000  # 20 Hz out of the box
