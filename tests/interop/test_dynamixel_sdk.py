"""ROBOTIS's official Python SDK (dynamixel-sdk 4.1.0) as the master against dxl-sim over a PTY.

The SDK never byte-stuffs on transmit, so every value it writes here is free of FF FF FD.
"""

import time

import pytest
from dynamixel_sdk import (
    COMM_SUCCESS,
    GroupBulkRead,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

ADDR_RETURN_DELAY = 9
ADDR_OPERATING_MODE = 11
ADDR_TORQUE_ENABLE = 64
ADDR_LED = 65
ADDR_GOAL_CURRENT = 102
ADDR_PRESENT_CURRENT = 126
ADDR_PRESENT_POSITION = 132
ADDR_PRESENT_TEMPERATURE = 146
ACCESS_ERROR = 7


@pytest.fixture
def bus(sim):
    port = PortHandler(sim.link)
    assert port.openPort()
    assert port.setBaudRate(1000000)
    ph = PacketHandler(2.0)
    yield port, ph
    port.closePort()


def ok(result, error=0):
    assert result == COMM_SUCCESS, f"comm result {result}"
    assert error == 0, f"device error {error}"


def s16(v):
    return v - 0x10000 if v & 0x8000 else v


def s32(v):
    return v - 0x100000000 if v & 0x80000000 else v


def test_ping_reports_the_model_number(bus):
    port, ph = bus
    model, result, error = ph.ping(port, 6)
    ok(result, error)
    assert model == 1020  # XM430-W350
    found, result = ph.broadcastPing(port)
    ok(result)
    assert sorted(found) == [6, 7]
    assert found[6][0] == 1020


def test_read_and_write(bus, sim):
    port, ph = bus
    ok(*ph.write1ByteTxRx(port, 6, ADDR_RETURN_DELAY, 5))
    value, result, error = ph.read1ByteTxRx(port, 6, ADDR_RETURN_DELAY)
    ok(result, error)
    assert value == 5
    assert sim.get(6, ADDR_RETURN_DELAY, 1) == bytes([5])
    ok(*ph.write2ByteTxRx(port, 6, ADDR_GOAL_CURRENT, 0x0123))
    value, result, error = ph.read2ByteTxRx(port, 6, ADDR_GOAL_CURRENT)
    ok(result, error)
    assert value == 0x0123
    position, result, error = ph.read4ByteTxRx(port, 6, ADDR_PRESENT_POSITION)
    ok(result, error)
    assert abs(s32(position) - 1593) <= 2  # the simulated wrist starts at 140 deg
    # EEPROM is locked while torque is on: the device answers Access Error.
    ok(*ph.write1ByteTxRx(port, 6, ADDR_TORQUE_ENABLE, 1))
    result, error = ph.write1ByteTxRx(port, 6, ADDR_OPERATING_MODE, 0)
    assert result == COMM_SUCCESS and error == ACCESS_ERROR


def test_sync_write_and_sync_read(bus, sim):
    port, ph = bus
    sw = GroupSyncWrite(port, ph, ADDR_LED, 1)
    assert sw.addParam(6, [1])
    assert sw.addParam(7, [0])
    ok(sw.txPacket())
    assert sim.get(6, ADDR_LED, 1) == b"\x01"
    assert sim.get(7, ADDR_LED, 1) == b"\x00"
    sr = GroupSyncRead(port, ph, ADDR_PRESENT_CURRENT, 10)
    assert sr.addParam(6)
    assert sr.addParam(7)
    ok(sr.txRxPacket())
    for dxl_id in (6, 7):
        assert sr.isAvailable(dxl_id, ADDR_PRESENT_POSITION, 4)
        assert abs(s32(sr.getData(dxl_id, ADDR_PRESENT_POSITION, 4)) - 1593) <= 2
    led = GroupSyncRead(port, ph, ADDR_LED, 1)
    led.addParam(6)
    led.addParam(7)
    ok(led.txRxPacket())
    assert (led.getData(6, ADDR_LED, 1), led.getData(7, ADDR_LED, 1)) == (1, 0)


def test_fast_sync_read(bus, sim):
    port, ph = bus
    sr = GroupSyncRead(port, ph, ADDR_PRESENT_POSITION, 4)
    sr.addParam(6)
    sr.addParam(7)
    ok(sr.fastSyncRead())
    for dxl_id in (6, 7):
        want = int.from_bytes(sim.get(dxl_id, ADDR_PRESENT_POSITION, 4), "little", signed=True)
        assert abs(s32(sr.getData(dxl_id, ADDR_PRESENT_POSITION, 4)) - want) <= 2


def test_bulk_read_and_fast_bulk_read(bus, sim):
    port, ph = bus
    ok(*ph.write1ByteTxRx(port, 7, ADDR_RETURN_DELAY, 3))
    br = GroupBulkRead(port, ph)
    assert br.addParam(6, ADDR_PRESENT_POSITION, 4)
    assert br.addParam(7, ADDR_RETURN_DELAY, 1)
    ok(br.txRxPacket())
    assert abs(s32(br.getData(6, ADDR_PRESENT_POSITION, 4)) - 1593) <= 2
    assert br.getData(7, ADDR_RETURN_DELAY, 1) == 3
    ok(br.fastBulkRead())
    assert br.getData(7, ADDR_RETURN_DELAY, 1) == 3
    assert abs(s32(br.getData(6, ADDR_PRESENT_POSITION, 4)) - 1593) <= 2


def test_torque_on_and_goal_current_moves_the_joint(bus, sim):
    port, ph = bus
    ok(*ph.write1ByteTxRx(port, 6, ADDR_TORQUE_ENABLE, 0))
    ok(*ph.write1ByteTxRx(port, 6, ADDR_OPERATING_MODE, 0))
    # The mode write reset Goal Current to Current Limit; set it to 0 before torque-on.
    value, result, error = ph.read2ByteTxRx(port, 6, ADDR_GOAL_CURRENT)
    ok(result, error)
    assert value == 1193
    ok(*ph.write2ByteTxRx(port, 6, ADDR_GOAL_CURRENT, 0))
    ok(*ph.write1ByteTxRx(port, 6, ADDR_TORQUE_ENABLE, 1))
    start, result, error = ph.read4ByteTxRx(port, 6, ADDR_PRESENT_POSITION)
    ok(result, error)
    ok(*ph.write2ByteTxRx(port, 6, ADDR_GOAL_CURRENT, 40))  # +108 mA
    time.sleep(0.5)
    now, result, error = ph.read4ByteTxRx(port, 6, ADDR_PRESENT_POSITION)
    ok(result, error)
    assert s32(now) - s32(start) > 100, (start, now)
    velocity, result, error = ph.read4ByteTxRx(port, 6, 128)
    ok(result, error)
    assert s32(velocity) > 0
    current, result, error = ph.read2ByteTxRx(port, 6, ADDR_PRESENT_CURRENT)
    ok(result, error)
    assert s16(current) > 0
    # Negative goal (0xFFD8 = -40): the joint turns back.
    ok(*ph.write2ByteTxRx(port, 6, ADDR_GOAL_CURRENT, 0xFFD8))
    time.sleep(0.5)
    velocity, result, error = ph.read4ByteTxRx(port, 6, 128)
    ok(result, error)
    assert s32(velocity) < 0
    ok(*ph.write1ByteTxRx(port, 6, ADDR_TORQUE_ENABLE, 0))
    assert sim.get(6, ADDR_TORQUE_ENABLE, 1) == b"\x00"
