"""(sent, received) table tests of every ESP301 driver command against a scripted port."""

import numpy as np
import pytest

from drivers.errors import AxisError, DeviceTimeout, LimitError, NotReadyError, PositionLost, ProtocolError
from drivers.esp301 import COMMANDS, NO_ERROR, Esp301Stage, render
from drivers.stage import AxisLimits, MotionSettings
from stage_fakes import ScriptedPort

OK = "0, 451322, NO ERROR DETECTED\r\n"
ON3, OFF3 = "1\r\n1\r\n1\r\n", "0\r\n0\r\n0\r\n"
MO_Q = "1MO?;2MO?;3MO?\r"
MOTORS_Q = "1MO?;2MO?;3MO?;1MD?;2MD?;3MD?\r"  # motor_state(): on/off and motion done
# what enable sends after the motors are on: speeds and limits again (the controller forgot them)
SETTINGS = [(f"{n}VA20.0000;{n}AC40.0000;{n}SL-180.0000;{n}SR180.0000;TB?\r", OK) for n in (1, 2, 3)]
# after a failed read the driver flushes, asks VE? and drops every line up to its answer
RESYNC = ("VE?\r", "ESP301 Version 3.0.1\r\n")


def make(script, **kw):
    port = ScriptedPort(script)
    kw.setdefault("timeout_s", 0.05)
    return Esp301Stage(port, configure=False, **kw), port


TABLE = [
    # (call, [(sent, received), ...], expected result)
    (lambda s: s.actual_deg(), [("1TP?;2TP?;3TP?\r", "1.5000\r\n-2.2500\r\n0.0000\r\n")], [1.5, -2.25, 0.0]),
    (lambda s: s.commanded_deg(), [("1DP?;2DP?;3DP?\r", "1.0\r\n2.0\r\n3.0\r\n")], [1.0, 2.0, 3.0]),
    (lambda s: s.enable(), [("1MO;2MO;3MO;TB?\r", OK), *SETTINGS, (MO_Q, ON3)], None),
    (lambda s: s.disable(), [("1MF;2MF;3MF;TB?\r", OK)], None),
    (lambda s: s.stop(), [(MO_Q, ON3), ("1ST;2ST;3ST;TB?\r", OK)], None),
    # stop with some motors off: nST only to the axes whose motor is on (nST to one off is an error)
    (lambda s: s.stop(), [(MO_Q, "1\r\n0\r\n0\r\n"), ("1ST;TB?\r", OK)], None),
    (lambda s: s.stop(), [(MO_Q, OFF3)], None),  # every motor off: nothing to stop, nothing sent
    (lambda s: [m.enabled for m in s.motor_state()],
     [("1MO?;2MO?;3MO?;1MD?;2MD?;3MD?\r", "1\r\n0\r\n1\r\n1\r\n1\r\n0\r\n")], [True, False, True]),
    (lambda s: s.abort(), [("AB\r", "")], None),
    (lambda s: s.set_velocity([5, 6, 7.25]), [("1VA5.0000;2VA6.0000;3VA7.2500;TB?\r", OK)], None),
    (lambda s: s.set_acceleration([10, 20, 30]), [("1AC10.0000;2AC20.0000;3AC30.0000;TB?\r", OK)], None),
    (lambda s: s.set_limits([AxisLimits(-10, 10)] * 3),
     [("1SL-10.0000;1SR10.0000;TB?\r", OK), ("2SL-10.0000;2SR10.0000;TB?\r", OK),
      ("3SL-10.0000;3SR10.0000;TB?\r", OK)], None),
    (lambda s: s.query([("motion_done", 1), ("motion_done", 2)]), [("1MD?;2MD?\r", "0\r\n1\r\n")], [0, 1]),
    (lambda s: s.query([("motor_state", 2)]), [("2MO?\r", "1\r\n")], [1]),
    (lambda s: s.query([("velocity", 1), ("accel", 1)]), [("1VA?;1AC?\r", "20.0\r\n40.0\r\n")], [20.0, 40.0]),
    (lambda s: s.query([("left_limit", 3), ("right_limit", 3)]), [("3SL?;3SR?\r", "-170\r\n170\r\n")], [-170.0, 170.0]),
    (lambda s: s.query([("units", 1)]), [("1SN?\r", "7\r\n")], [7]),
    (lambda s: s.query([("error_code", None)]), [("TE?\r", "0\r\n")], [0]),
    (lambda s: s.query([("error", None)]), [("TB?\r", OK)], [(0, 451322, "NO ERROR DETECTED")]),
    (lambda s: s.query([("version", None)]), [("VE?\r", "ESP301 Version 3.0.1\r\n")], ["ESP301 Version 3.0.1"]),
    (lambda s: s.query([("ident", 1)]), [("1ID?\r", "URS100BPP\r\n")], ["URS100BPP"]),
    (lambda s: s._hw_move(np.array([1.0, -2.0, 3.5])), [("1PA1.0000;2PA-2.0000;3PA3.5000;TB?\r", OK)], None),
    (lambda s: s._hw_poll().tolist(), [("1MD?;2MD?;3MD?;TB?\r", "1\r\n0\r\n1\r\n" + OK)], [True, False, True]),
    (lambda s: s._hw_home(), [("1OR0;2OR0;3OR0;TB?\r", OK)], None),
    (lambda s: s.command([("move_rel", 2, -1.5)]), [("2PR-1.5000;TB?\r", OK)], None),
    (lambda s: s.command([("home", 1, 0)]), [("1OR0;TB?\r", OK)], None),
    (lambda s: s.read_errors(), [("TB?\r", "104, 9, POSITIVE HARDWARE LIMIT DETECTED\r\n"), ("TB?\r", OK)],
     [(104, 9, "POSITIVE HARDWARE LIMIT DETECTED")]),
]


@pytest.mark.parametrize("call,script,expected", TABLE)
def test_command_table(call, script, expected):
    stage, port = make(script)
    result = call(stage)
    if expected is not None:
        if isinstance(result, np.ndarray):
            np.testing.assert_allclose(result, expected)
        else:
            assert result == expected
    assert port.done(), f"not sent: {list(port.script)}"


def test_every_mnemonic_is_in_one_table():
    mnemonics = {c.fmt.replace("{n}", "")[:2] for c in COMMANDS.values()}
    assert mnemonics >= {"PA", "PR", "TP", "DP", "MD", "MO", "MF", "OR", "ST", "AB", "VA", "AC",
                         "SL", "SR", "SN", "TE", "TB", "VE", "ID"}
    assert render("move_abs", 3, 1.23456) == "3PA1.2346"


def test_axis_error_carries_axis_code_message():
    stage, _ = make([("2PR1.0000;TB?\r", "204, 5, POSITIVE HARDWARE LIMIT DETECTED\r\n"),
                     (MOTORS_Q, ON3 + ON3)], axis_numbers=(1, 2, 3), names=("X", "Y", "Z"))
    with pytest.raises(AxisError) as ei:
        stage.command([("move_rel", 2, 1.0)])
    assert (ei.value.axis, ei.value.code, ei.value.message) == ("Y", 204, "POSITIVE HARDWARE LIMIT DETECTED")
    # remembered as the axis's alarm until the next enable
    assert [m.alarm_code for m in stage.motor_state()] == [0, 204, 0]


def test_motor_not_enabled_from_the_controller_is_not_ready():
    stage, _ = make([("1PA1.0000;TB?\r", "113, 5, MOTOR NOT ENABLED\r\n")], axis_numbers=(1,), names=("X",))
    with pytest.raises(NotReadyError) as ei:
        stage.command([("move_abs", 1, 1.0)])
    assert "X" in ei.value.reasons and "113" in str(ei.value)


def test_general_error_has_no_axis():
    stage, _ = make([(MO_Q, ON3), ("1ST;2ST;3ST;TB?\r", "6, 5, COMMAND DOES NOT EXIST\r\n")])
    with pytest.raises(AxisError) as ei:
        stage.stop()
    assert ei.value.axis is None and ei.value.code == 6


def test_stale_reply_is_dropped_by_resync():
    # the first answer comes late, after the timeout: it precedes the VE? answer and is dropped
    stage, port = make([("1TP?\r", ""), ("VE?\r", "1.0000\r\nESP301 Version 3.0.1\r\n"),
                        ("1TP?\r", "1.0000\r\n"), ("2TP?\r", "2.0000\r\n")])
    assert stage.query([("actual", 1)]) == [1.0]
    assert stage.query([("actual", 2)]) == [2.0]


def test_query_retried_after_garbled_reply():
    # the garbled reply is asked again alone, after a resync; the replies that arrived are kept
    stage, port = make([("1TP?;2TP?;3TP?\r", b"\xb1.0\r\n2.0\r\n3.0\r\n"), RESYNC, ("1TP?\r", "1.0\r\n")])
    np.testing.assert_allclose(stage.actual_deg(), [1, 2, 3])
    assert port.done() and stage.retry_count == 1


def test_query_retried_after_missing_reply():
    stage, port = make([("VE?\r", ""), RESYNC, ("VE?\r", "ESP301\r\n")])
    assert stage.query([("version", None)]) == ["ESP301"]


def test_short_answer_keeps_the_replies_its_forms_place():
    # one MD? line lost: TB?'s answer can only be the last line (kept: asking TB? again would read the
    # next FIFO entry); which MD? was lost cannot be told, so the three are asked again
    stage, port = make([("1MD?;2MD?;3MD?;TB?\r", "1\r\n0\r\n" + OK), RESYNC, ("1MD?;2MD?;3MD?\r", "1\r\n0\r\n1\r\n")])
    assert stage.query([("motion_done", n) for n in (1, 2, 3)] + [("error", None)]) == \
        [1, 0, 1, (0, 451322, "NO ERROR DETECTED")]
    assert port.done()
    # positions and motor states differ in form: a lost MO? line costs only the MO? queries
    stage, port = make([(START_Q, "1.0000\r\n2.0000\r\n3.0000\r\n1\r\n1\r\n"), RESYNC,
                        (MO_Q, ON3)])
    assert stage.query([("actual", n) for n in (1, 2, 3)] + [("motor_state", n) for n in (1, 2, 3)]) == \
        [1.0, 2.0, 3.0, 1, 1, 1]
    assert port.done()


def test_lost_error_report_in_a_poll_is_not_asked_again():
    garbled = b"\xb0, 1, NO ERROR DETECTED\r\n"
    stage, port = make([("1MD?;2MD?;3MD?;TB?\r", b"1\r\n1\r\n0\r\n" + garbled),
                        RESYNC, ("1TP?;2TP?;3TP?\r", "1.0\r\n2.0\r\n3.0\r\n")])
    assert stage._hw_poll().tolist() == [True, True, False] and stage.lost_error_reports == 1
    np.testing.assert_allclose(stage.actual_deg(), [1, 2, 3])  # resynchronised first
    assert port.done()


def test_error_report_that_arrived_is_raised_even_when_the_poll_fails():
    stage, port = make([("1MD?;2MD?;3MD?;TB?\r", b"\xb1\r\n1\r\n0\r\n204, 5, POSITIVE HARDWARE LIMIT DETECTED\r\n"),
                        RESYNC, ("1MD?\r", "")], retries=1)
    with pytest.raises(AxisError) as ei:
        stage._hw_poll()
    assert ei.value.code == 204 and port.done()


def test_query_retries_are_bounded():
    stage, port = make([("1TP?\r", ""), RESYNC] * 2 + [("1TP?\r", "")], retries=2)
    with pytest.raises(DeviceTimeout):
        stage.query([("actual", 1)])
    assert port.sent.count(b"1TP?\r") == 3 and port.done()
    # the next exchange resynchronises first
    port.script.extend((a.encode(), b.encode()) for a, b in [RESYNC, ("1TP?\r", "4.0\r\n")])
    assert stage.query([("actual", 1)]) == [4.0] and port.done()


def test_each_reply_has_its_own_retries():
    # retries=1: line 2 garbled twice runs out, line 1 garbled once does not; the error names line 2's
    # reply and carries what did arrive
    stage, port = make([("1TP?;2TP?;3TP?\r", b"\xb1.0\r\n\xb2.0\r\n3.0\r\n"), RESYNC,
                        ("1TP?;2TP?\r", b"1.0\r\n\xb2.0\r\n")], retries=1)
    with pytest.raises(ProtocolError, match=r"garbled reply b'\\xb2") as ei:
        stage.actual_deg()
    assert ei.value.replies == [1.0, None, 3.0] and port.done()


def test_a_line_lost_among_replies_that_look_alike_costs_each_a_share():
    # retries=1: one MD? answer lost twice among three that cannot be told apart costs each 2/3 of
    # its one retry, not two retries (a whole-line count gave up here: issue 18, seed 3)
    poll = [("motion_done", n) for n in (1, 2, 3)] + [("error", None)]
    stage, port = make([("1MD?;2MD?;3MD?;TB?\r", "1\r\n0\r\n" + OK), RESYNC,
                        ("1MD?;2MD?;3MD?\r", "1\r\n0\r\n"), RESYNC,
                        ("1MD?;2MD?;3MD?\r", "1\r\n0\r\n1\r\n")], retries=1)
    assert stage.query(poll) == [1, 0, 1, (0, 451322, NO_ERROR)] and stage.retry_count == 2
    assert port.done()
    # a reply that is lost every time still runs out: its own line garbled twice
    stage, port = make([("1MD?;2MD?;3MD?;TB?\r", b"1\r\n\xb0\r\n1\r\n" + OK.encode()), RESYNC,
                        ("2MD?\r", b"\xb0\r\n")], retries=1)
    with pytest.raises(ProtocolError) as ei:
        stage.query(poll)
    assert ei.value.replies == [1, None, 1, (0, 451322, NO_ERROR)] and port.done()


def test_resyncs_unanswered_in_a_row_are_bounded():
    # the link goes quiet: 1TP? is sent once, then only VE? until retries + 1 of them went unanswered
    stage, port = make([("1TP?\r", ""), ("VE?\r", ""), ("VE?\r", ""), ("VE?\r", "")], retries=2)
    with pytest.raises(DeviceTimeout, match="no reply within"):
        stage.query([("actual", 1)])
    assert port.done() and port.sent.count(b"1TP?\r") == 1


def test_late_resync_answer_is_skipped_where_it_turns_up():
    # the first resync's VE? answer comes too late; the second resync takes it for its own, and its
    # own answer then arrives before the reply to the query: recognised and skipped
    version = "ESP301 Version 3.0.1\r\n"
    stage, port = make([("1TP?\r", ""), ("VE?\r", ""), ("VE?\r", version + version), ("1TP?\r", "1.0\r\n")])
    assert stage.query([("actual", 1)]) == [1.0] and port.done()


def test_unparsable_reply_is_a_protocol_error_after_retries():
    stage, port = make([("1TP?\r", "hello\r\n"), RESYNC, ("1TP?\r", "hello\r\n")], retries=1)
    with pytest.raises(ProtocolError):
        stage.query([("actual", 1)])
    assert port.done()


def test_move_is_never_retried_nor_its_lost_error_report_asked_again():
    # the reply to the move line's TB? is lost: PA is never sent twice, and TB? is not asked again
    # (it would read the next FIFO entry, and a 0 there says nothing about the move): the watcher's
    # MD?/TP? decide (a refused move ends far from its target); the link is resynchronised first
    stage, port = make([("1PA1.0000;TB?\r", ""), RESYNC, ("1MD?;TB?\r", "1\r\n" + OK)], axis_numbers=(1,),
                       names=("X",), limits=[AxisLimits(-5, 5)], velocity_deg_s=[1], acceleration_deg_s2=[1])
    stage.command([("move_abs", 1, 1.0)])
    assert [s for s in port.sent if b"PA" in s] == [b"1PA1.0000;TB?\r"] and stage.lost_error_reports == 1
    assert stage._hw_poll().tolist() == [True] and port.done()


def test_lost_error_report_of_settings_is_checked_by_reading_them_back():
    line = "1VA5.0000;2VA6.0000;3VA7.2500;TB?\r"
    stage, port = make([(line, ""), RESYNC, ("1VA?;2VA?;3VA?\r", "5.0000\r\n6.0000\r\n7.2500\r\n")])
    stage.set_velocity([5, 6, 7.25])
    assert port.done() and list(stage.velocity_deg_s()) == [5, 6, 7.25]
    stage, port = make([(line, ""), RESYNC, ("1VA?;2VA?;3VA?\r", "5.0000\r\n20.0000\r\n7.2500\r\n")])
    with pytest.raises(AxisError, match=r"2VA6.0000 not in effect: 2VA\? reads 20.0") as ei:
        stage.set_velocity([5, 6, 7.25])
    assert ei.value.axis == "Y" and port.done()
    # motors off: MO? must read 0
    stage, port = make([("1MF;2MF;3MF;TB?\r", b"\xb0, 1, NO ERROR DETECTED\r\n"), RESYNC, (MO_Q, OFF3)])
    stage.disable()
    assert port.done()


def test_lost_error_report_of_motor_on_is_checked_by_reading_the_motors():
    # the answer to 1MO;2MO;3MO's TB? is lost; MO? says axis 2 did not come on: an error naming it
    stage, port = make([("1MO;2MO;3MO;TB?\r", ""), RESYNC, (MO_Q, "1\r\n0\r\n1\r\n")])
    with pytest.raises(AxisError, match=r"2MO not in effect: 2MO\? reads 0") as ei:
        stage.enable()
    assert ei.value.axis == "Y" and port.done()


def test_lost_error_report_and_no_answer_to_the_resyncs_is_a_link_down():
    # retries=1: two VE? unanswered after the lost report (found at 5 %: one lost VE? is no proof)
    stage, port = make([("1PA1.0000;TB?\r", ""), ("VE?\r", ""), ("VE?\r", "")], axis_numbers=(1,),
                       names=("X",), retries=1)
    with pytest.raises(DeviceTimeout, match=r"nor to 2 VE\? after it .*link is down"):
        stage.command([("move_abs", 1, 1.0)])
    assert port.done() and [s for s in port.sent if b"PA" in s] == [b"1PA1.0000;TB?\r"]
    stage, port = make([("1PA1.0000;TB?\r", ""), ("VE?\r", ""), RESYNC], axis_numbers=(1,), names=("X",), retries=1)
    stage.command([("move_abs", 1, 1.0)])  # the second VE? answered: in step (the watcher checks the move)
    assert port.done() and stage.lost_error_reports == 1


def test_read_errors_goes_on_past_a_lost_entry():
    # the first entry's answer is garbled: it is gone from the FIFO; the next read (after a resync)
    # gets the next entry, and the FIFO is read until it says no error
    stage, port = make([("TB?\r", b"\xb1\x30\x35, 3, NEGATIVE HARDWARE LIMIT DETECTED\r\n"), RESYNC,
                        ("TB?\r", "104, 9, POSITIVE HARDWARE LIMIT DETECTED\r\n"), ("TB?\r", OK)])
    assert stage.read_errors() == [(104, 9, "POSITIVE HARDWARE LIMIT DETECTED")]
    assert stage.lost_error_reports == 1 and port.done()


def test_refused_move_whose_error_report_is_lost_fails_off_target():
    # the controller refused 1PA1 (its report lost on the line, and gone from the FIFO): the poll says
    # done, no error; the table stands where it started: the watcher fails the move and stops the axis
    stage, port = make([(START_Q.replace("2TP?;3TP?;", "").replace(";2MO?;3MO?", ""), "0.0000\r\n1\r\n"),
                        ("1PA1.0000;TB?\r", ""), RESYNC,
                        ("1MD?;TB?\r", "1\r\n" + OK), ("1TP?\r", "0.0000\r\n"),
                        ("1MO?\r", "1\r\n"), ("1MO?\r", "1\r\n"), ("1ST;TB?\r", OK)],
                       axis_numbers=(1,), names=("X",), limits=[AxisLimits(-5, 5)],
                       velocity_deg_s=[1], acceleration_deg_s2=[1])
    st = stage.move([1.0])
    with pytest.raises(AxisError, match="stopped at 0.0000 deg, target 1.0000 deg"):
        st.wait(5)
    assert stage.lost_error_reports == 1 and port.done()


def test_limit_refused_before_any_byte():
    stage, port = make([], limits=[AxisLimits(-10, 10), AxisLimits(-20, 20), AxisLimits(-5, 5)])
    with pytest.raises(LimitError) as ei:
        stage.move([0, 0, 7.5])
    e = ei.value
    assert (e.axis, e.target_deg, e.limit_deg) == ("Z", 7.5, 5.0)
    assert "Z" in str(e) and "7.5" in str(e) and "5.0" in str(e)
    with pytest.raises(LimitError):
        stage.move([float("nan"), 0, 0])
    assert port.sent == []


def test_configure_sequence():
    script = [("VE?\r", "ESP301 Version 3.0.1\r\n"), ("TB?\r", OK), ("1SN?;2SN?;3SN?\r", "7\r\n7\r\n7\r\n")]
    for n in (1, 2, 3):
        script.append((f"{n}VA20.0000;{n}AC40.0000;{n}SL-180.0000;{n}SR180.0000;TB?\r", OK))
    port = ScriptedPort(script)
    stage = Esp301Stage(port, timeout_s=0.05)
    assert stage.version.startswith("ESP301") and port.done()


def test_configure_refuses_wrong_units():
    script = [("VE?\r", "ESP301\r\n"), ("TB?\r", OK), ("1SN?;2SN?;3SN?\r", "7\r\n2\r\n7\r\n")]
    with pytest.raises(Exception, match="units"):
        Esp301Stage(ScriptedPort(script), timeout_s=0.05)


def test_lines_longer_than_80_characters_are_refused_unsent():
    stage, port = make([])
    with pytest.raises(ValueError, match="80"):
        stage.command([("set_velocity", n, 123456.0) for n in (1, 2, 3)] * 2)
    assert port.sent == []


START_Q = "1TP?;2TP?;3TP?;1MO?;2MO?;3MO?\r"  # start positions and motor states, one line


def test_whole_move_sequence():
    stage, port = make([(START_Q, "0\r\n0\r\n0\r\n" + ON3),
                        ("1PA1.0000;2PA2.0000;3PA3.0000;TB?\r", OK),
                        ("1MD?;2MD?;3MD?;TB?\r", "1\r\n1\r\n1\r\n" + OK),
                        ("1TP?;2TP?;3TP?\r", "1.0001\r\n1.9990\r\n3.0000\r\n")])
    st = stage.move([1, 2, 3])
    st.wait(5)
    assert st.success and port.done()
    np.testing.assert_allclose(st.actual_deg, [1.0001, 1.999, 3.0])


def test_error_seen_while_polling_fails_the_move_and_stops_every_axis():
    stage, port = make([(START_Q, "0\r\n0\r\n0\r\n" + ON3),
                        ("1PA1.0000;2PA-2.0000;3PA3.0000;TB?\r", OK),
                        ("1MD?;2MD?;3MD?;TB?\r", "0\r\n1\r\n0\r\n205, 7, NEGATIVE HARDWARE LIMIT DETECTED\r\n"),
                        (MO_Q, ON3), ("1ST;2ST;3ST;TB?\r", OK)])
    st = stage.move([1, -2, 3])
    with pytest.raises(AxisError) as ei:
        st.wait(5)
    assert (ei.value.axis, ei.value.code) == ("Y", 205)
    assert port.done()



def test_a_poll_slowed_by_retries_past_the_motion_timeout_is_not_a_stall():
    # the poll goes out in time; its garbled MD? is asked again only after a resync that takes 0.5 s
    # (past the move's 0.2 s timeout) and says "not done": that is news from before the deadline, so
    # the watcher polls again (and the move is done) instead of calling the axis stalled
    one = dict(axis_numbers=(1,), names=("X",), limits=[AxisLimits(-5, 5)], velocity_deg_s=[10],
               acceleration_deg_s2=[100], settings=MotionSettings(timeout_margin_s=0.2, poll_interval_s=0.001))
    stage, port = make([("1TP?;1MO?\r", "0.0000\r\n1\r\n"), ("1PA0.0100;TB?\r", OK),
                        ("1MD?;TB?\r", b"\xb0\r\n" + OK.encode()), ("VE?\r", ""), RESYNC, ("1MD?\r", "0\r\n"),
                        ("1MD?;TB?\r", "1\r\n" + OK), ("1TP?\r", "0.0100\r\n")], **one)
    st = stage.move([0.01])
    st.wait(5)
    assert st.success and port.done()


# ------------------------------------------------------------------ power states (docs/protocols.md section 2)
def test_power_up_move_is_refused_before_the_wire():
    # a controller just powered up: motors off.  Only the state query goes out, never nPA.
    stage, port = make([(START_Q, "0\r\n0\r\n0\r\n" + OFF3)] * 2)
    with pytest.raises(NotReadyError) as ei:
        stage.move([1, 2, 3])
    assert set(ei.value.reasons) == {"X", "Y", "Z"} and "motor off" in str(ei.value)
    assert "enable" in str(ei.value)  # says what to do
    assert not any(b"PA" in s for s in port.sent)
    with pytest.raises(NotReadyError):
        stage.home()
    assert port.done() and not any(b"OR" in s for s in port.sent)


def test_power_up_sequence_enable_then_move():
    stage, port = make([("1MO;2MO;3MO;TB?\r", OK), *SETTINGS, (MO_Q, ON3),
                        (START_Q, "0\r\n0\r\n0\r\n" + ON3),
                        ("1PA1.0000;2PA2.0000;3PA3.0000;TB?\r", OK),
                        ("1MD?;2MD?;3MD?;TB?\r", "1\r\n1\r\n1\r\n" + OK),
                        ("1TP?;2TP?;3TP?\r", "1.0\r\n2.0\r\n3.0\r\n"), (MOTORS_Q, ON3 + ON3)])
    stage.enable()
    stage.move([1, 2, 3]).wait(5)
    states = stage.motor_state()
    assert port.done()
    assert all(m.enabled and not m.referenced and not m.position_lost for m in states)


def test_enable_that_leaves_a_motor_off_fails_naming_it():
    stage, port = make([("1MO;2MO;3MO;TB?\r", OK), *SETTINGS, (MO_Q, "1\r\n0\r\n1\r\n"),
                        ("TB?\r", "202, 9, AMPLIFIER FAULT DETECTED\r\n"), ("TB?\r", OK)])
    with pytest.raises(Exception, match="axis Y: motor did not turn on.*AMPLIFIER"):
        stage.enable()


def test_power_cycle_between_moves_is_position_lost_and_nothing_is_sent():
    stage, port = make([("1MO;2MO;3MO;TB?\r", OK), *SETTINGS, (MO_Q, ON3),
                        (START_Q, "0\r\n0\r\n0\r\n" + OFF3), (MOTORS_Q, OFF3 + ON3)])
    stage.enable()
    stage.mark_referenced()
    with pytest.raises(PositionLost) as ei:
        stage.move([1, 2, 3])
    assert ei.value.axes == ["X", "Y", "Z"] and "home" in str(ei.value)
    assert not any(b"PA" in s for s in port.sent)
    assert all(m.position_lost and not m.referenced and not m.enabled for m in stage.motor_state())
    assert port.done()


def test_power_cycle_during_a_move_fails_it_as_position_lost_without_a_stop():
    # mid-move the controller restarts: motion "done", positions 0, motors off.  The stop that
    # follows every failure sends no nST (every motor is off).
    stage, port = make([("1MO;2MO;3MO;TB?\r", OK), *SETTINGS, (MO_Q, ON3),
                        (START_Q, "0\r\n0\r\n0\r\n" + ON3),
                        ("1PA10.0000;2PA0.0000;3PA0.0000;TB?\r", OK),
                        ("1MD?;2MD?;3MD?;TB?\r", "1\r\n1\r\n1\r\n" + OK),
                        ("1TP?;2TP?;3TP?\r", "0.0\r\n0.0\r\n0.0\r\n"),
                        (MO_Q, OFF3), (MO_Q, OFF3)])
    stage.enable()
    st = stage.move([10, 0, 0])
    with pytest.raises(PositionLost, match="went off during the move"):
        st.wait(5)
    assert port.done() and not any(b"ST" in s for s in port.sent)


def test_home_references_the_axes():
    stage, port = make([("1MO;2MO;3MO;TB?\r", OK), *SETTINGS, (MO_Q, ON3),
                        (START_Q, "5\r\n5\r\n5\r\n" + ON3), ("1OR0;2OR0;3OR0;TB?\r", OK),
                        ("1MD?;2MD?;3MD?;TB?\r", "1\r\n1\r\n1\r\n" + OK),
                        ("1TP?;2TP?;3TP?\r", "0.0\r\n0.0\r\n0.0\r\n"),
                        (MOTORS_Q, ON3 + ON3)])
    stage.enable()
    stage.home().wait(5)
    assert all(m.referenced and m.enabled for m in stage.motor_state())
    assert port.done()
