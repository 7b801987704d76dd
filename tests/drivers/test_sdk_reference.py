"""The ROBOTIS dynamixel-sdk as an independent reference: same bytes as ours, and it talks to our chain."""

from __future__ import annotations

import pytest

from drivers.dynamixel import protocol as p
from hil.dynamixel_chain import ChainPort, DynamixelChain

sdk = pytest.importorskip("dynamixel_sdk")
from hil.robotis_sdk import sdk_port  # noqa: E402


@pytest.fixture
def sdk_setup():
    chain = DynamixelChain.of([1, 2])
    port = ChainPort(chain)
    port.written = []
    return chain, port, sdk_port(port), sdk.PacketHandler(2.0)


def test_sdk_bytes_equal_ours(sdk_setup):
    chain, port, ph, pk = sdk_setup
    model, rc, _ = pk.ping(ph, 1)
    assert rc == sdk.COMM_SUCCESS and model == 1020
    pk.read4ByteTxRx(ph, 1, 132)
    pk.write4ByteTxRx(ph, 1, 116, 512)
    gr = sdk.GroupSyncRead(ph, pk, 132, 4)
    gr.addParam(1), gr.addParam(2)
    assert gr.txRxPacket() == sdk.COMM_SUCCESS
    gw = sdk.GroupSyncWrite(ph, pk, 116, 4)
    gw.addParam(1, [150, 0, 0, 0]), gw.addParam(2, [170, 0, 0, 0])
    gw.txPacket()
    ours = [p.ping(1), p.read(1, 132, 4), p.write(1, 116, (512).to_bytes(4, "little")), p.sync_read(132, 4, [1, 2]),
            p.sync_write(116, 4, [(1, (150).to_bytes(4, "little")), (2, (170).to_bytes(4, "little"))])]
    assert port.written == ours


def test_sdk_drives_the_chain(sdk_setup):
    chain, port, ph, pk = sdk_setup
    assert pk.write1ByteTxRx(ph, 2, 64, 1)[:2] == (sdk.COMM_SUCCESS, 0)
    assert pk.write4ByteTxRx(ph, 2, 116, 3000)[:2] == (sdk.COMM_SUCCESS, 0)
    gr = sdk.GroupSyncRead(ph, pk, 126, 10)
    gr.addParam(1), gr.addParam(2)
    assert gr.txRxPacket() == sdk.COMM_SUCCESS
    assert gr.getData(2, 132, 4) == 3000 and gr.getData(1, 132, 4) == 2048
    assert gr.fastSyncRead() == sdk.COMM_SUCCESS
    assert gr.getData(2, 132, 4) == 3000
    # EEPROM with torque on: the access error reaches the SDK as its status error
    rc, err = pk.write1ByteTxRx(ph, 2, 11, 4)
    assert rc == sdk.COMM_SUCCESS and err == 7
    chain[1].silent = True
    assert pk.ping(ph, 1)[1] == sdk.COMM_RX_TIMEOUT
