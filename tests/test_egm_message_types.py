"""A datagram of another message type than data is refused under its own counter and
named by its type, not taken for an undecodable one."""

import numpy as np
import pytest
from abb_robot_client._egm_protobuf import egm_pb2

from drake_pathfollow.egm.driven_loop import DescribeRefusals
from drake_pathfollow.egm.messages import MakeEgmRobot
from drake_pathfollow.egm.udp_transport import COUNTER_NAMES

from test_egm_driven_loop_clock import Cell
from test_egm_station import Q0

Header = egm_pb2.EgmHeader


@pytest.mark.parametrize("mtype, counter", [
    (Header.MSGTYPE_PATH_CORRECTION, "dropped_type_path_correction"),
    (Header.MSGTYPE_CORRECTION, "dropped_type_correction"),
    (Header.MSGTYPE_COMMAND, "dropped_type_command")])
def test_a_datagram_of_another_type_has_its_own_counter_and_reason(mtype, counter):
    cell = Cell(np.zeros(6), clock=None)
    try:
        for seqno in range(3):
            message = MakeEgmRobot(seqno=seqno, tm_ms=4 * seqno, position=Q0)
            message.header.mtype = mtype
            cell.robot.socket.sendto(message.SerializeToString(), cell.robot.address)
        name = Header.MessageType.Name(mtype)
        with pytest.raises(TimeoutError, match=(
                rf"3 datagrams received, 3 refused: 3 of message type {name}, not data")):
            cell.loop.WaitForFirstMessage(0.2)
        counters = cell.transport.counters()
    finally:
        cell.Close()
    assert counter in COUNTER_NAMES
    assert counters[counter] == 3
    assert counters["dropped_undecodable"] == 0
    refused, reasons = DescribeRefusals(counters)
    assert (refused, reasons) == (3, f"3 of message type {name}, not data")
