"""hilbench.wire: frame lengths, arbitration and what the bus adds, against hand-worked values."""

from __future__ import annotations

import can
import pytest

from conftest import DBC
from firmware_sim import EcuConfig
from hilbench.scenario import Scenario, run_scenario
from hilbench.settings import DbcConfig, RunConfig
from hilbench.wire import Wire, WireConfig, frame_bits


def _msg(frame_id, n=8, extended=False):
    return can.Message(arbitration_id=frame_id, data=bytes(n), is_extended_id=extended)


@pytest.mark.parametrize("n", range(9))
def test_frame_bits_worst_case_stuffing_is_55_plus_10n(n):
    """Davis et al. 2007 for an 11-bit id: 8n + 47 + floor((34 + 8n - 1)/4) = 55 + 10n."""
    assert frame_bits(n) == 55 + 10 * n
    assert frame_bits(n, stuffing=False) == 47 + 8 * n


def test_frame_bits_known_values():
    assert frame_bits(8) == 135 and frame_bits(8, stuffing=False) == 111
    assert frame_bits(8, extended=True) == 160  # 64 + 67 + floor(117 / 4)
    assert frame_bits(0, extended=True) == 80  # 67 + floor(53 / 4)
    with pytest.raises(ValueError, match="0 to 8 data bytes"):
        frame_bits(9)


@pytest.mark.parametrize(
    "bitrate,us", [(125_000, 1080), (250_000, 540), (500_000, 270), (1_000_000, 135)]
)
def test_an_8_byte_frame_takes_135_bit_times(bitrate, us):
    wire = Wire(WireConfig(bitrate=bitrate))
    assert wire.frame_ns(_msg(0x100)) == us * 1000
    wire.submit(_msg(0x100), 0)
    assert wire.advance(0) == []
    assert wire.next_event_ns() == us * 1000
    (got,) = wire.advance(us * 1000)
    assert got.timestamp == pytest.approx(us * 1e-6) and got.arbitration_id == 0x100


def test_lowest_id_wins_arbitration_when_the_bus_falls_idle():
    """Three frames ready at 0 at 500 kbit/s: 0x100, 0x200, 0x300 end at 270, 540, 810 us."""
    wire = Wire(WireConfig(bitrate=500_000))
    for frame_id in (0x300, 0x100, 0x200):
        wire.submit(_msg(frame_id), 0)
    got = []
    for t in (0, 270_000, 540_000, 810_000):
        got += [(m.arbitration_id, round(m.timestamp * 1e9)) for m in wire.advance(t)]
    assert got == [(0x100, 270_000), (0x200, 540_000), (0x300, 810_000)]
    assert wire.next_event_ns() is None


def test_arbitration_does_not_preempt_a_frame_being_sent():
    """0x300 starts at 0; 0x100 becomes ready at 100 us, but waits until 270 us."""
    wire = Wire(WireConfig(bitrate=500_000))
    wire.submit(_msg(0x300), 0)
    wire.advance(0)
    wire.submit(_msg(0x100), 100_000)
    assert wire.advance(100_000) == []
    (first,) = wire.advance(270_000)
    (second,) = wire.advance(540_000)
    assert (first.arbitration_id, second.arbitration_id) == (0x300, 0x100)
    assert round(second.timestamp * 1e9) == 540_000
    assert wire.stats.max_wait_ns == 170_000  # ready at 100 us, on the bus at 270 us


def test_bus_load_by_hand():
    """Ten 8-byte frames in 10 ms at 500 kbit/s: 10 x 270 us busy = 27 % load."""
    wire = Wire(WireConfig(bitrate=500_000))
    for k in range(10):
        wire.submit(_msg(0x100 + k), k * 1_000_000)
        wire.advance(k * 1_000_000)
        wire.advance(k * 1_000_000 + 270_000)
    assert wire.stats.delivered == 10 and wire.stats.busy_ns == 2_700_000
    assert wire.stats.load(0.010) == pytest.approx(0.27)


def test_an_overloaded_bus_says_so_by_its_offered_load():
    """An 8-byte frame every 200 us at 500 kbit/s (270 us each): the nodes offer 135 % of
    the bus. The load saturates at 100 % and the queue grows by a frame every 770 us."""
    wire = Wire(WireConfig(bitrate=500_000))
    for k in range(50):  # 10 ms
        t = k * 200_000
        wire.advance(t)
        wire.submit(_msg(0x100), t)
        wire.advance(t)
    wire.advance(10_000_000)
    assert wire.stats.offered_load(0.010) == pytest.approx(50 * 270e-6 / 0.010)  # 1.35
    assert wire.stats.load(0.010) <= 1.0
    # 37 frames have finished by 10 ms (37 x 270 us = 9.99 ms), 13 wait or are on the bus
    assert wire.stats.delivered == 37 and wire.stats.pending == 13


def test_an_overloaded_bench_bus_is_named_in_the_error(tmp_path):
    """250 kbit/s at a 1 ms ECU period: level, speed and voltage frames alone need 162 %
    of the bus; the status frames (lowest priority) never get through, so the tester never
    sees RUN. The error says why, in one line."""
    from hilbench.errors import ConfigError

    s = Scenario(
        name="o",
        ecu=EcuConfig(kp=12, ki=15, kd=3, period_s=0.001, phase_s=0.0),
        run=RunConfig(duration_s=0.5),
        wire=WireConfig(bitrate=250_000),
    )
    with pytest.raises(
        ConfigError, match=r"the bus is overloaded \(the frames offered need 1\d\d %"
    ):
        run_scenario(s, tmp_path / "run.log")


def test_a_pure_latency_without_frame_time():
    wire = Wire(WireConfig(bitrate=None, latency_s=0.005))
    wire.submit(_msg(0x100), 1_000_000)
    assert wire.next_event_ns() == 6_000_000
    assert wire.advance(5_999_999) == []
    (got,) = wire.advance(6_000_000)
    assert got.timestamp == pytest.approx(0.006)


def _deliveries(config, n=200):
    wire = Wire(config)
    times = []
    for k in range(n):
        t = k * 10_000_000
        wire.submit(_msg(0x100), t)
        while (event := wire.next_event_ns()) is not None and event < t + 10_000_000:
            times += [round(m.timestamp * 1e9) - t for m in wire.advance(event)]
    return times, wire


def test_jitter_is_seeded_and_within_its_bounds():
    config = WireConfig(bitrate=None, latency_s=0.002, jitter_s=0.001, seed=7)
    a, _ = _deliveries(config)
    b, _ = _deliveries(config)
    c, _ = _deliveries(WireConfig(bitrate=None, latency_s=0.002, jitter_s=0.001, seed=8))
    assert a == b and a != c
    assert all(2_000_000 <= d <= 3_000_000 for d in a)
    assert max(a) - min(a) > 900_000  # it spreads over the interval


def test_loss_is_seeded_and_counted():
    config = WireConfig(bitrate=1_000_000, loss=0.25, seed=1)
    a, wire = _deliveries(config, n=4000)
    b, _ = _deliveries(config, n=4000)
    assert a == b
    assert wire.stats.lost + wire.stats.delivered == 4000
    assert wire.stats.lost / 4000 == pytest.approx(0.25, abs=0.02)
    assert wire.stats.lost_by_id == {0x100: wire.stats.lost}


@pytest.mark.parametrize(
    "bad,says",
    [
        ({"bitrate": 300_000}, "bitrate: must be one of"),
        ({"latency_s": -1}, "latency_s"),
        ({"loss": 1.0}, "loss"),
    ],
)
def test_bad_settings_are_refused(bad, says):
    with pytest.raises(ValueError, match=says):
        WireConfig(**bad)


def test_the_bench_on_a_500k_wire(tmp_path):
    """The sensors sample at k x 10 ms; on a 500 kbit/s wire the level frame (0x110) wins
    arbitration over the speed frame (0x120) sampled at the same instant and is on the bus
    270 us later, the speed frame 540 us later. Bus load: every frame is 8 bytes, 135 bits."""
    import cantools

    result = run_scenario(
        Scenario(
            name="wire",
            ecu=EcuConfig(kp=12, ki=15, kd=3, period_s=0.01, phase_s=0.002),
            run=RunConfig(step_at_s=0.1, duration_s=1.0),
            wire=WireConfig(bitrate=500_000),
        ),
        tmp_path / "wire.log",
    )
    db = cantools.database.load_file(str(DBC))
    with can.LogReader(str(tmp_path / "wire.log")) as reader:
        msgs = list(reader)
    level = [m.timestamp for m in msgs if m.arbitration_id == 0x110]
    speed = [m.timestamp for m in msgs if m.arbitration_id == 0x120]
    assert len(level) > 100
    for k, t in enumerate(level[:50]):
        assert t == pytest.approx(k * 0.01 + 270e-6, abs=1e-6)
    for k, t in enumerate(speed[:50]):
        assert t == pytest.approx(k * 0.01 + 540e-6, abs=1e-6)
    frames = sum(result.frames.values())
    assert all(db.get_message_by_frame_id(m.arbitration_id).length == 8 for m in msgs)
    end_s = result.runtime.end_s
    assert result.wire["load"] == pytest.approx(frames * 135 / 500_000 / end_s, rel=1e-3)
    assert result.wire["lost"] == 0 and result.ecu["ignored_frames"] == 0
    assert result.bench.steady_state == pytest.approx(1.0, abs=0.01)


def test_the_cli_puts_the_wire_in_the_json(tmp_path):
    import json

    from hilbench.cli import main

    assert (
        main(
            [
                "run",
                "--duration",
                "1",
                "--bitrate",
                "250k",
                "--latency",
                "0.001",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    data = json.loads((tmp_path / "run.json").read_text())
    assert data["settings"]["wire"]["bitrate"] == 250_000
    assert data["settings"]["wire"]["latency_s"] == 0.001
    wire = data["runs"][0]["wire"]
    assert wire["lost"] == 0 and 0 < wire["load"] < 1


@pytest.mark.parametrize(
    "args,says",
    [
        (["--bitrate", "300k"], "argument --bitrate: must be one of 125k, 250k, 500k, 1M"),
        (["--loss", "1.5"], "--loss: must be a probability in [0, 1)"),
        (["--latency", "-1"], "--latency: must be a finite number >= 0"),
        # In real time the wire is a gateway between two buses: on a shared bus, name the ECU's.
        (
            ["--realtime", "--bus", "socketcan:vcan0", "--bitrate", "500k"],
            "name the ECU's with --ecu-bus",
        ),
    ],
)
def test_bad_wire_options_are_one_line(args, says, tmp_path, capsys):
    from hilbench.cli import main

    try:
        status = main(["run", *args, "--out", str(tmp_path)])
    except SystemExit as stop:  # argparse's own errors exit from inside main
        status = stop.code
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]


def test_a_12_bit_level_variant_dbc_quantises_what_the_bus_carries(tmp_path):
    """dbc/variants/level_12bit.dbc: the level signal is 12 bits of 0.5 mm. Decoded from the
    log with cantools, every level on the bus is a whole number of 0.5 mm steps; with
    pump.dbc (1 um steps) most are not."""
    import cantools

    from conftest import ROOT

    def levels(dbc, name):
        scenario = Scenario(
            name=name,
            ecu=EcuConfig(kp=12, ki=15, kd=3, period_s=0.01, phase_s=0.001),
            run=RunConfig(step_at_s=0.1, duration_s=1.0),
            dbc=DbcConfig(file=str(dbc)),
        )
        run_scenario(scenario, tmp_path / f"{name}.log")
        db = cantools.database.load_file(str(dbc))
        with can.LogReader(str(tmp_path / f"{name}.log")) as reader:
            return [
                db.decode_message(m.arbitration_id, m.data)["Level"]
                for m in reader
                if m.arbitration_id == 0x110
            ]

    coarse = levels(ROOT / "dbc" / "variants" / "level_12bit.dbc", "coarse")
    fine = levels(DBC, "fine")
    steps = [v / 0.0005 for v in coarse]
    assert len(coarse) > 100 and max(coarse) > 1.0
    assert all(abs(s - round(s)) < 1e-6 for s in steps)
    off_grid = [v for v in fine if abs(v / 0.0005 - round(v / 0.0005)) > 1e-3]
    assert len(off_grid) > 0.9 * len(fine[20:])  # after the step, nearly every sample
