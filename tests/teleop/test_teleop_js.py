"""The js backend against real js_event bytes: golden records, a FIFO, a regular file."""

import os

import pytest

from aopi_hw.teleop.devices import DeviceLost, NoDeviceError
from aopi_hw.teleop.js import (
    JS_EVENT_AXIS,
    JS_EVENT_BUTTON,
    JS_EVENT_INIT,
    JoystickDevice,
    decode_js_events,
    encode_js_event,
    read_js_name,
)


def test_golden_bytes():
    # time 0x01020304 ms, value -2 (0xfffe), type axis|init, number 5 -- little-endian
    assert encode_js_event(JS_EVENT_AXIS | JS_EVENT_INIT, 5, -2, 0x01020304) == \
        bytes([0x04, 0x03, 0x02, 0x01, 0xFE, 0xFF, 0x82, 0x05])


def test_decode_values_flags_and_tail():
    data = (encode_js_event(JS_EVENT_BUTTON | JS_EVENT_INIT, 4, 1, 7)
            + encode_js_event(JS_EVENT_AXIS, 1, -32767)
            + encode_js_event(JS_EVENT_AXIS, 0, -32768)      # clamps to -1
            + encode_js_event(0x04, 0, 3)                    # unknown type: skipped
            + encode_js_event(JS_EVENT_AXIS, 3, 16384)[:5])  # half a record
    events, tail = decode_js_events(data, t_s=2.5)
    assert [(e.kind, e.number, e.value, e.init) for e in events] == [
        ("button", 4, 1.0, True), ("axis", 1, -1.0, False), ("axis", 0, -1.0, False)]
    assert events[0].device_time_ms == 7 and all(e.t_s == 2.5 for e in events)
    assert len(tail) == 5


def test_fifo_init_events_and_name_fallback(js_script, clock):
    dev = js_script.open(clock)
    assert dev.name == js_script.path          # JSIOCGNAME fails on a FIFO: the path
    assert dev.num_axes is None and dev.num_buttons is None
    assert dev.poll() == []                     # nothing yet, but alive
    js_script.init_state(buttons=(0, 0, 0, 0, 1) + (0,) * 6)
    clock.advance(0.1)
    evs = dev.poll()
    assert len(evs) == 19 and all(e.init for e in evs)
    assert dev.num_axes == 8 and dev.num_buttons == 11      # learnt from the INIT events
    assert [e.value for e in evs if e.kind == "button"][4] == 1.0
    assert dev.last_alive_s == clock.now()
    dev.close()
    dev.close()                                             # idempotent


def test_record_split_across_reads(js_script, clock):
    dev = js_script.open(clock)
    rec = encode_js_event(JS_EVENT_AXIS, 1, 16384)
    os.write(js_script.wfd, rec[:3])
    assert dev.poll() == []
    os.write(js_script.wfd, rec[3:])
    (e,) = dev.poll()
    assert e.number == 1 and e.value == pytest.approx(16384 / 32767)


def test_writer_closing_is_device_lost_and_stays_lost(js_script, clock):
    dev = js_script.open(clock)
    js_script.button(4, True)
    assert len(dev.poll()) == 1
    js_script.unplug()
    with pytest.raises(DeviceLost, match="end of stream"):
        dev.poll()
    with pytest.raises(DeviceLost):
        dev.poll()


def test_regular_file_eof_is_not_loss(tmp_path, clock):
    p = tmp_path / "pad.js"
    p.write_bytes(encode_js_event(JS_EVENT_BUTTON | JS_EVENT_INIT, 0, 0))
    dev = JoystickDevice(str(p), clock=clock)
    assert [e.init for e in dev.poll()] == [True]
    assert dev.poll() == []                       # end of file: no events yet, still alive
    with open(p, "ab") as f:                      # the script grows
        f.write(encode_js_event(JS_EVENT_BUTTON, 0, 1))
    (e,) = dev.poll()
    assert (e.kind, e.number, e.value, e.init) == ("button", 0, 1.0, False)
    dev.close()


def test_missing_path(tmp_path, clock):
    with pytest.raises(NoDeviceError, match="no joystick device"):
        JoystickDevice(str(tmp_path / "js9"), clock=clock)


def test_name_ioctl_fails_cleanly_on_a_file(tmp_path):
    p = tmp_path / "f"
    p.write_bytes(b"")
    fd = os.open(p, os.O_RDONLY)
    try:
        assert read_js_name(fd) is None
    finally:
        os.close(fd)
