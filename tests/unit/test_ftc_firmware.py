"""The firmware side of active fault tolerance (issue 16): the ``FTC_*`` parameters, the
bank's fault gain set (``--ftc-bank-gains``), ``--ftc`` on ``firmware-sim``, the estimate in
telemetry and in the onboard log, and the flight loop's one announcement of a detection, on
a flight whose plant is the core's own kernel called in process (no zenoh, no sockets)."""

import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from firmware_sim.autopilot import main as firmware
from firmware_sim.autopilot.clock import Clock
from firmware_sim.autopilot.flight import (
    ANNOUNCEMENT_CHARS,
    FlightConfig,
    FlightLoop,
    FlightSummary,
    FtcDetection,
    ScriptedReference,
    link_lag,
)
from firmware_sim.autopilot.plant_link import PlantSample
from firmware_sim.autopilot.recorder import RunRecorder
from firmware_sim.core.control import O_MOTOR
from firmware_sim.core.dynamics import PLANT_OUTPUT_SIZE, PLANT_SCRATCH_SHAPE, plant_tick_one
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.faults import ACTIVE_SIZE, FaultSpec, active_faults_one, fault_vector
from firmware_sim.core.ftc import (
    COMMAND_HISTORY_ROWS,
    FC_LOOP_DELAY_TICKS,
    FC_MODE,
    FO_ACTIVE_MODE,
    FO_DETECT_TIME,
    FO_DETECTED,
    FO_EFFECTIVENESS,
    FO_MOTOR,
    FO_SPEED_LOSS,
    FTC_MODES,
    FTC_OUTPUT_SIZE,
    ftc_config,
)
from firmware_sim.core.gains import PRESETS, preset
from firmware_sim.core.guidance import REF_HOVER, REF_STEP, REFERENCE_PARAM_SIZE
from firmware_sim.core.model import PELICAN
from firmware_sim.core.sim import MT_UPRIGHT
from firmware_sim.mavlink.interface import VehicleView
from firmware_sim.mavlink.telemetry import (
    FTC_ARRAY_ID,
    FTC_NAMES,
    debug_float_array_message,
    named_value_float_message,
)
from firmware_sim.parameters.controller import (
    bank_gains,
    bank_parameters,
    controller_gains,
    ftc_configuration,
    parameter_values,
)
from firmware_sim.parameters.definitions import FTC_MODE_VALUES, PARAMETERS
from firmware_sim.parameters.errors import ParameterRangeError
from firmware_sim.parameters.store import ParameterStore
from firmware_sim.wire.dataflash import encode, preamble
from gcs_tools.traces import read_trace

pytestmark = pytest.mark.unit

TICK_US = 2500


# -- parameters -----------------------------------------------------------------------------


def test_ftc_mode_names_core_s_modes_in_core_s_numbers_and_defaults_to_passive() -> None:
    spec = PARAMETERS.spec("FTC_MODE")
    assert spec.values == {0: "passive", 1: "reallocate", 2: "bank", 3: "relaxed"}
    assert dict(FTC_MODE_VALUES) == {number: name for name, number in FTC_MODES.items()}
    assert (spec.default, spec.minimum, spec.maximum) == (0, 0, 3)


def test_an_ftc_mode_out_of_range_is_refused_and_the_old_value_kept() -> None:
    store = ParameterStore(PARAMETERS, None)
    with pytest.raises(ParameterRangeError, match="FTC_MODE"):
        store.set("FTC_MODE", 4)
    assert store.get("FTC_MODE") == 0
    store.set("FTC_MODE", 1)
    assert store.get("FTC_MODE") == 1


def test_the_default_parameters_give_core_s_default_configuration() -> None:
    defaults = ParameterStore(PARAMETERS, None).snapshot()
    assert np.array_equal(ftc_configuration(defaults), ftc_config(mode="passive"), equal_nan=True)
    store = ParameterStore(PARAMETERS, None)
    store.set("FTC_MODE", 2)
    config = ftc_configuration(store.snapshot())
    assert config[FC_MODE] == FTC_MODES["bank"] == 2


# -- the bank's fault gain set --------------------------------------------------------------


@pytest.mark.parametrize("controller", ["regular", "cascaded"])
def test_table6_bank_is_table6_of_the_flown_controller_with_the_flown_rest(controller: str) -> None:
    store = ParameterStore(PARAMETERS, None)
    store.set("SMC_TYPE", {"regular": 0, "cascaded": 1}[controller])
    gains = bank_gains(store.snapshot(), bank_parameters("table6"))
    expected = PRESETS["table6"].with_controller(controller)
    assert np.array_equal(gains.to_vector(), expected.to_vector())
    assert not np.array_equal(gains.to_vector(), controller_gains(store.snapshot()).to_vector())


def test_a_bank_file_replaces_its_gains_and_ignores_its_smc_type(tmp_path: Path) -> None:
    path = tmp_path / "tuned.parm"
    path.write_text("# a gcs tune result\nSMC_TYPE 0\nCSMC_Z_K_IN 20.5\nCSMC_RLL_C_IN 9\n")
    bank = bank_parameters(str(path))
    assert bank == {"CSMC_Z_K_IN": 20.5, "CSMC_RLL_C_IN": 9.0}
    flown = ParameterStore(PARAMETERS, None).snapshot()
    gains = bank_gains(flown, bank)
    assert gains.controller == "cascaded", "the bank changes gains, never the controller"
    assert gains.cascaded.k_inner[0] == 20.5 and gains.cascaded.c_inner[1] == 9.0
    assert gains.cascaded.c_outer == controller_gains(flown).cascaded.c_outer


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("CSMC_Z_K_IN 20\nPOS_XY_P 3\n", r"bank.parm:2: POS_XY_P is not a controller gain"),
        ("SMC_Z_K 1e9\n", r"bank.parm:1: .*SMC_Z_K.*maximum 500"),
        ("# nothing\n", r"no SMC_\* or CSMC_\* gain"),
    ],
)
def test_a_bad_bank_file_is_refused_naming_the_line_and_the_value(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "bank.parm"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        bank_parameters(str(path))


def test_a_bank_source_that_is_neither_table6_nor_a_parm_file_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"'table7': give table6 or a \.parm file"):
        bank_parameters("table7")
    with pytest.raises(ConfigError, match=r"missing\.parm"):
        bank_parameters("missing.parm")


# -- the command line -----------------------------------------------------------------------


def test_a_bad_ftc_mode_exits_2_naming_it_and_the_choices(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit) as exited:
        firmware.main(["--trajectory", "hover", "--ftc", "active"])
    assert exited.value.code == 2
    error = capsys.readouterr().err
    assert "--ftc: invalid choice: 'active'" in error
    assert "'passive', 'reallocate', 'bank', 'relaxed'" in error


def test_ftc_goes_with_a_trajectory_an_interactive_vehicle_takes_ftc_mode(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit) as exited:
        firmware.main(["--ftc", "bank"])
    assert exited.value.code == 2
    assert "--ftc go with --trajectory" in capsys.readouterr().err


@pytest.mark.parametrize("mode", list(FTC_MODES))
def test_ftc_sets_ftc_mode_of_a_scripted_flight(mode: str) -> None:
    arguments = firmware.build_parser().parse_args(["--trajectory", "helix", "--ftc", mode])
    arguments.vehicle = "1"
    store = firmware._store(arguments)
    assert store.get("FTC_MODE") == FTC_MODES[mode]
    config = firmware._flight_config(arguments, store)
    assert config.bank_gains == bank_parameters("table6")


def test_a_bad_bank_file_exits_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bank.parm"
    path.write_text("LOG_MAX_MB 3\n")
    with pytest.raises(SystemExit) as exited:
        firmware.main(["--trajectory", "hover", "--ftc", "bank", "--ftc-bank-gains", str(path)])
    assert exited.value.code == 2
    assert "bank.parm:1: LOG_MAX_MB is not a controller gain" in capsys.readouterr().err


def _summary(ftc_mode: int, detections: list[FtcDetection]) -> FlightSummary:
    metrics = np.zeros(16)
    metrics[:] = math.nan
    return FlightSummary(metrics, 400, 1.0, 1.0, ftc_mode=ftc_mode, detections=detections)


def test_the_summary_has_a_detection_line_only_off_passive_or_after_a_detection(
    capsys: pytest.CaptureFixture[str],
) -> None:
    config = FlightConfig(model=PELICAN)
    firmware._print_summary(_summary(0, []), config, scripted=False)
    passive = capsys.readouterr().out
    assert "fault detection" not in passive, "the default output stays as it was"
    firmware._print_summary(_summary(1, []), config, scripted=False)
    assert "fault detection (FTC_MODE reallocate): none\n" in capsys.readouterr().out
    detection = FtcDetection(20.0325, 2, 0.412, "passive")
    firmware._print_summary(_summary(0, [detection]), config, scripted=False)
    assert (
        "fault detection (FTC_MODE passive): motor 2 at 20.03 s, speed loss 41% (passive)\n"
        in capsys.readouterr().out
    )


def test_a_lockstep_summary_gives_the_spread_of_its_ticks_a_realtime_one_does_not(
    capsys: pytest.CaptureFixture[str],
) -> None:
    summary = _summary(0, [])
    summary.tick_wall_us = [100] * 98 + [300, 5000]
    firmware._print_summary(summary, FlightConfig(model=PELICAN, lockstep=True), scripted=False)
    # numpy's linear percentile: p99 lies 0.01 of the way from 300 to 5000.
    assert "tick wall time: p50 100 µs, p99 347 µs, max 5000 µs\n" in capsys.readouterr().out
    firmware._print_summary(summary, FlightConfig(model=PELICAN, lockstep=False), scripted=False)
    assert "tick wall time" not in capsys.readouterr().out


def test_a_detection_tells_motor_magnitude_time_and_reaction() -> None:
    text = FtcDetection(20.0325, 2, 0.412, "reallocate").describe()
    assert text == "FTC: motor 2 fault, speed loss 41% at 20.03 s, reallocating"
    common = FtcDetection(5.5, 5, 0.3, "passive").describe()
    assert common == "FTC: supply fault, speed loss 30% at 5.50 s, passive"
    longest = FtcDetection(99_999.994, 3, 1.0, "relaxed").describe()
    assert len(longest) <= ANNOUNCEMENT_CHARS, f"{longest!r}: the log's MSG would cut it"


# -- telemetry ------------------------------------------------------------------------------


def _view(ftc_output: np.ndarray | None) -> VehicleView:
    return VehicleView(
        time_us=20_000_000, state=np.zeros(12), setpoint=np.zeros(10), control=np.zeros(31),
        plant_output=np.zeros(9), armed=True, mode=3, system_status=4, landed=False,
        plant_connected=True, home=(47.0, 8.0, 488.0), home_world=np.zeros(3),
        ftc_output=ftc_output,
    )  # fmt: skip


def _estimate() -> np.ndarray:
    output = np.zeros(FTC_OUTPUT_SIZE)
    output[FO_EFFECTIVENESS : FO_EFFECTIVENESS + 4] = (1.0, 0.2116, 0.99, 1.0)
    output[FO_DETECTED], output[FO_MOTOR], output[FO_DETECT_TIME] = 1.0, 2.0, 20.0325
    output[FO_SPEED_LOSS], output[FO_ACTIVE_MODE] = 0.54, 1.0
    return output


def test_named_value_float_carries_the_estimate_beside_the_surfaces() -> None:
    messages = named_value_float_message(_view(_estimate()))
    values = {m.name: m.value for m in messages}
    assert [m.name for m in messages][-6:] == list(FTC_NAMES)
    assert FTC_NAMES == ("FTC_E1", "FTC_E2", "FTC_E3", "FTC_E4", "FTC_DET", "FTC_MOT")
    assert values["FTC_E2"] == pytest.approx(0.2116)
    assert (values["FTC_DET"], values["FTC_MOT"]) == (1.0, 2.0)
    assert "S_Z" in values and "JITTER_US" in values, "the SMC set is still there"
    assert len(named_value_float_message(_view(None))) == 6, "no estimate: the SMC set alone"


def test_the_ftc_array_follows_smc_in_the_same_stream_with_its_own_array_id() -> None:
    smc, ftc = debug_float_array_message(_view(_estimate()))
    assert (smc.name, smc.array_id) == ("SMC", 1)
    assert (ftc.name, ftc.array_id) == ("FTC", FTC_ARRAY_ID) and FTC_ARRAY_ID not in (1, 2)
    assert ftc.data[:FTC_OUTPUT_SIZE] == pytest.approx(list(_estimate()))
    assert ftc.time_usec == 20_000_000


# -- a flight: the flight loop, the core's plant kernel in process --------------------------


class CorePlantLink:
    """The plant as the plant process runs it (``core.dynamics.plant_tick_one``, a block of one
    lane, with the fault schedule), called in process, lockstep: the state of tick n+1 answers
    tick n."""

    def __init__(self, start: tuple[float, float, float]) -> None:
        self.state = np.zeros(12)
        self.state[0:3] = start
        self.faults = fault_vector([])
        self.model = PELICAN.to_vector()
        self.output = np.zeros(PLANT_OUTPUT_SIZE)
        self.active = np.zeros(ACTIVE_SIZE)
        self.scratch = np.zeros(PLANT_SCRATCH_SHAPE)
        self.substeps = 3

    def send_faults(self, faults: Any) -> Any:
        self.faults = faults
        return SimpleNamespace(sequence=1)

    def initial_sample(self) -> PlantSample:
        return self._sample(0)

    def send_motors(self, frame: int, time_us: int, speeds: Any, armed: bool) -> None:
        plant_tick_one(self.state, np.asarray(speeds, dtype=np.float64), self.faults,
                       self.model, frame * self.substeps, 1200.0, self.substeps, self.scratch,
                       self.output)  # fmt: skip

    def receive_state(self, frame: int, timeout_s: float) -> PlantSample:
        return self._sample(frame)

    def _sample(self, frame: int) -> PlantSample:
        active_faults_one(self.faults, frame * self.substeps / 1200.0, self.active)
        return PlantSample(frame, frame * TICK_US, self.state.copy(), self.output.copy(),
                           self.active.copy())  # fmt: skip


class MessageLogger:
    """Stands in for the onboard logger: keeps each tick's FTC output and every MSG."""

    def __init__(self) -> None:
        self.ftc: list[np.ndarray] = []
        self.texts: list[str] = []

    def tick(self, time_us: int, *values: Any) -> None:
        self.ftc.append(np.array(values[6]))

    def statustext(self, text: str) -> None:
        self.texts.append(text)

    def faults_scheduled(self, specs: Any) -> None:
        pass


def _hover(
    mode: str, fault: FaultSpec | None, seconds: float, recorder: RunRecorder | None = None
) -> tuple[FlightLoop, Any]:
    store = ParameterStore(PARAMETERS, None)
    store.set("FTC_MODE", FTC_MODES[mode])
    params = np.zeros(REFERENCE_PARAM_SIZE)
    params[0:3] = (0.0, 0.0, 1.0)
    config = FlightConfig(
        model=PELICAN, faults=(fault,) if fault else (), duration_s=seconds,
        bank_gains=bank_parameters("table6"),
    )  # fmt: skip
    logger: Any = MessageLogger()
    link: Any = CorePlantLink((0.0, 0.0, 1.0))
    reference = ScriptedReference(REF_HOVER, params)
    loop = FlightLoop(config, link, store, reference, recorder=recorder, logger=logger)
    return loop, loop.run()


def test_a_motor_fault_is_detected_announced_once_and_logged_every_tick() -> None:
    fault = FaultSpec((2,), "speed", 0.3, 2.0)
    loop, summary = _hover("reallocate", fault, 4.0)
    (detection,) = summary.detections
    assert detection.motor == 2 and detection.mode == "reallocate"
    assert 2.0 < detection.time_s < 2.5, f"detected at {detection.time_s} s, onset 2 s"
    # Told as estimated at the detection tick (past the threshold's 10.6 %, still
    # converging); the estimate streamed and logged goes on to the fault's 30 %.
    assert 0.106 < detection.speed_loss <= 0.3, f"told {detection.speed_loss:.3f}"
    logger = loop.logger
    assert isinstance(logger, MessageLogger)
    assert logger.texts == [detection.describe()], "one announcement, in the log's MSG"
    assert len(logger.ftc) == 1600, "an FTC record every tick"
    before, after = logger.ftc[700], logger.ftc[-1]
    assert before[FO_DETECTED] == 0.0 and math.isnan(before[FO_DETECT_TIME])
    assert after[FO_DETECTED] == 1.0 and after[FO_ACTIVE_MODE] == FTC_MODES["reallocate"]
    assert after[FO_EFFECTIVENESS + 1] == pytest.approx(0.7**2, abs=0.01)
    assert after[FO_SPEED_LOSS] == pytest.approx(0.3, abs=0.01)
    healthy = after[[FO_EFFECTIVENESS + i for i in (0, 2, 3)]]
    assert healthy == pytest.approx(1.0, abs=0.01)


def test_passive_detects_and_tells_but_flies_the_paper_s_command() -> None:
    fault = FaultSpec((2,), "speed", 0.3, 2.0)
    passive, summary = _hover("passive", fault, 3.0)
    assert [d.mode for d in summary.detections] == ["passive"]
    assert summary.detections[0].describe().endswith(", passive")
    reallocating, _ = _hover("reallocate", fault, 3.0)
    assert not np.array_equal(passive.control[O_MOTOR : O_MOTOR + 4],
                              reallocating.control[O_MOTOR : O_MOTOR + 4])  # fmt: skip


def test_a_fault_free_hover_detects_nothing() -> None:
    loop, summary = _hover("bank", None, 3.0)
    assert summary.detections == [] and loop.announcements == []
    assert loop.ftc_output[FO_EFFECTIVENESS : FO_EFFECTIVENESS + 4] == pytest.approx(1.0, abs=0.02)


# -- reading the estimate back: gcs plot's traces -------------------------------------------


def test_the_run_file_carries_the_estimate_and_the_trace_its_truth(tmp_path: Path) -> None:
    recorder = RunRecorder()
    loop, summary = _hover("reallocate", FaultSpec((2,), "speed", 0.3, 2.0), 4.0, recorder)
    path = tmp_path / "run.npz"
    recorder.save(path, summary.metrics, {"parameters": {"SMC_TYPE": 1}})
    with np.load(path) as run:
        assert run["ftc"].shape == (1600, FTC_OUTPUT_SIZE)
        assert np.array_equal(run["ftc"][-1], loop.ftc_output, equal_nan=True)
    trace = read_trace(path)
    assert trace.effectiveness is not None and trace.effectiveness_truth is not None
    truth = trace.effectiveness_truth.values
    assert truth[0] == pytest.approx([1, 1, 1, 1]) and truth[-1] == pytest.approx([1, 0.49, 1, 1])
    assert trace.effectiveness.values[-1] == pytest.approx(truth[-1], abs=0.01)
    [detection] = trace.detections()
    assert detection.time_s == pytest.approx(summary.detections[0].time_s)
    assert detection.text.startswith("detected: motor2 ")


def test_a_log_s_ftc_records_give_the_estimate_and_flt_the_truth(tmp_path: Path) -> None:
    def tick(t_us: int, e2: float, det: float) -> bytes:
        track = encode("TRK", t_us, *[0.0] * 12) + encode("EUL", t_us, *[0.0] * 9)
        mot = 2.0 if det else 0.0
        return track + encode("FTC", t_us, 1.0, e2, 1.0, 1.0, det, mot, 1 - math.sqrt(e2), 0.0)

    data = preamble() + tick(0, 1.0, 0.0)
    data += encode("FLT", 10_000, 2, "speed", 0.3, 0.01, 1)  # the plant's onset
    data += tick(10_000, 0.8, 0.0) + tick(20_000, 0.5, 1.0)
    data += encode("FLT", 30_000, 2, "speed", 0.3, 0.01, 2) + tick(30_000, 0.9, 1.0)
    path = tmp_path / "00000001.BIN"
    path.write_bytes(data)
    trace = read_trace(path)
    assert trace.effectiveness is not None and trace.effectiveness_truth is not None
    assert trace.effectiveness.column(1).tolist() == pytest.approx([1.0, 0.8, 0.5, 0.9])
    assert trace.effectiveness_truth.column(1).tolist() == pytest.approx([1, 0.49, 0.49, 1])
    assert [(e.time_s, e.text) for e in trace.detections()] == [(0.02, "detected: motor2 29%")]


class ModeSwitch:
    """A tick observer that sets FTC_MODE = reallocate at one tick, as a PARAM_SET in flight."""

    def __init__(self, at_us: int) -> None:
        self.at_us = at_us

    def on_tick(self, loop: FlightLoop, sample: PlantSample, time_us: int, fresh: bool) -> None:
        if time_us == self.at_us:
            loop.store.set("FTC_MODE", FTC_MODES["reallocate"])


def test_ftc_mode_set_in_flight_takes_effect_at_the_next_tick() -> None:
    store = ParameterStore(PARAMETERS, None)
    params = np.zeros(REFERENCE_PARAM_SIZE)
    params[0:3] = (0.0, 0.0, 1.0)
    config = FlightConfig(
        model=PELICAN, faults=(FaultSpec((2,), "speed", 0.3, 1.0),), duration_s=3.0
    )
    logger: Any = MessageLogger()
    switch_us = 2_000_000
    loop = FlightLoop(
        config, CorePlantLink((0.0, 0.0, 1.0)), store,  # type: ignore[arg-type]
        ScriptedReference(REF_HOVER, params), observer=ModeSwitch(switch_us), logger=logger,
    )  # fmt: skip
    summary = loop.run()
    [detection] = summary.detections
    assert detection.mode == "passive" and 1.0 < detection.time_s < 1.5
    modes = [int(row[FO_ACTIVE_MODE]) for row in logger.ftc]
    switch_tick = switch_us // TICK_US
    assert modes[switch_tick] == FTC_MODES["passive"], "the tick of the set still flies passive"
    assert modes[switch_tick + 1] == FTC_MODES["reallocate"], "the next tick reallocates"
    assert summary.ftc_mode == FTC_MODES["reallocate"]


def test_a_second_motor_s_fault_is_told_too_once() -> None:
    store = ParameterStore(PARAMETERS, None)
    store.set("FTC_MODE", FTC_MODES["reallocate"])
    params = np.zeros(REFERENCE_PARAM_SIZE)
    params[0:3] = (0.0, 0.0, 1.0)
    faults = (FaultSpec((2,), "speed", 0.3, 1.0), FaultSpec((1,), "speed", 0.4, 2.5))
    config = FlightConfig(model=PELICAN, faults=faults, duration_s=4.0)
    logger: Any = MessageLogger()
    link: Any = CorePlantLink((0.0, 0.0, 1.0))
    loop = FlightLoop(config, link, store, ScriptedReference(REF_HOVER, params), logger=logger)
    summary = loop.run()
    assert [d.motor for d in summary.detections] == [2, 1], summary.detections
    first, second = summary.detections
    assert 1.0 < first.time_s < 1.5 and 2.5 < second.time_s < 3.0
    assert logger.texts == [first.describe(), second.describe()]


def test_the_loop_s_delays_reach_the_estimator() -> None:
    """With --link-delay-ticks and --command-delay-ticks the estimator pairs each state with
    the command that drove it (core.ftc's FC_LOOP_DELAY_TICKS): their sum."""
    config = FlightConfig(model=PELICAN, state_delay_ticks=2, command_delay_ticks=3)
    link: Any = CorePlantLink((0.0, 0.0, 1.0))
    store = ParameterStore(PARAMETERS, None)
    loop = FlightLoop(config, link, store, ScriptedReference(REF_HOVER, np.zeros(8)))
    assert loop.ftc_config[FC_LOOP_DELAY_TICKS] == 5
    expected = ftc_config(mode="passive", loop_delay_ticks=5)
    assert np.array_equal(loop.ftc_config, expected)


def test_the_link_lag_counts_ticks_behind_the_command_of_the_tick_before() -> None:
    """The plant names the command its step integrated; the lag is how far that command is
    behind the one lockstep pairs with (tick n - 1), across the 32-bit wrap of the frame."""
    assert [link_lag(10, frame) for frame in (9, 8, 7)] == [0, 1, 2]
    assert link_lag(2**32 + 3, 2**32 - 1) == 3  # the plant names frames modulo 2**32
    assert link_lag(10, None) == 0  # a plant older than wire 1.2: the lockstep pairing
    assert link_lag(5, 5) >= COMMAND_HISTORY_ROWS  # a command from after: no pair at all


class PunctualClock(Clock):
    """A realtime loop's clock read as if every tick started on time, one period after the
    last: the links below step the plant once per tick whatever the wall clock does, and with
    this clock the flight is the same on a busy machine (the loop still waits on the wall
    clock, but late ticks change neither the reference's time nor the controller's)."""

    def __init__(self, period_us: int) -> None:
        super().__init__(simulated=False)
        self.period_us = period_us
        self.readings = 0

    def now_us(self) -> int:
        reading = self.readings * self.period_us
        self.readings += 1
        return reading


class LaggingPlantLink(CorePlantLink):
    """:class:`CorePlantLink` as a realtime plant and link deliver it: a state every tick,
    but each step integrates the command of this tick's predecessor or one or two before it
    (a seeded pattern: the command arrived after the plant's step, or the state came late),
    and the state names that command's frame, as the plant does, unless ``names`` is off."""

    def __init__(self, start: tuple[float, float, float], *, names: bool) -> None:
        super().__init__(start)
        self.names = names
        self.lags = np.random.default_rng(0).integers(0, 3, 97)
        self.frame = 0
        self.sent: list[tuple[int, np.ndarray]] = []

    def send_motors(self, frame: int, time_us: int, speeds: Any, armed: bool) -> None:
        self.sent.append((frame, np.asarray(speeds, dtype=np.float64).copy()))

    def latest_state(self) -> PlantSample:
        lag = int(self.lags[self.frame % len(self.lags)])
        frame: int | None = None  # before the first command: none, the motors stopped
        command = np.zeros(4)
        if self.sent:
            frame, command = self.sent[max(0, len(self.sent) - 1 - lag)]
        plant_tick_one(self.state, command, self.faults, self.model,
                       self.frame * self.substeps, 1200.0, self.substeps, self.scratch,
                       self.output)  # fmt: skip
        self.frame += 1
        sample = self._sample(self.frame)
        sample.command_frame = frame if self.names else None
        return sample


def _fly_a_lagging_step(names: bool) -> tuple[FlightSummary, list[int], np.ndarray, Any]:
    """A 1 m step from hover at 1 m, realtime, reallocate, through :class:`LaggingPlantLink`:
    the summary, each tick's link lag, the lowest η̂ of each motor, and the link."""
    params = np.array([0.0, 0.0, 1.0, 1.0, 0.5, 0.5, 0.2, 0.0])  # REF_STEP's parameters
    config = FlightConfig(model=PELICAN, lockstep=False, duration_s=1.5, wait_method="sleep")
    link: Any = LaggingPlantLink((0.0, 0.0, 1.0), names=names)
    store = ParameterStore(PARAMETERS, None)
    store.set("FTC_MODE", FTC_MODES["reallocate"])
    lags: list[int] = []
    lowest = np.ones(4)

    class Watcher:
        def on_tick(self, loop: FlightLoop, sample: PlantSample, time_us: int, fresh: bool) -> None:
            lags.append(loop.link_lag)
            effectiveness = loop.ftc_output[FO_EFFECTIVENESS : FO_EFFECTIVENESS + 4]
            np.minimum(lowest, effectiveness, out=lowest)

    loop = FlightLoop(config, link, store, ScriptedReference(REF_STEP, params), Watcher())
    loop.clock = PunctualClock(config.period_us)
    return loop.run(), lags, lowest, link


def test_realtime_pairs_each_transition_with_the_command_the_plant_names() -> None:
    """Realtime through a link that lags the command each plant step integrates by 0-2 ticks:
    paired by the frame the plant names, the estimate of a 1 m step stays within 1e-4 of
    healthy and nothing is detected; paired as in lockstep (the plant names none), the same
    flight reads every rotor near lost and detects a false supply fault (1.405 s into the
    flight at the default FTC_PERSIST of 0.2 s, on the punctual clock)."""
    summary, lags, lowest, link = _fly_a_lagging_step(names=True)
    assert lags[3:] == [int(link.lags[tick % 97]) for tick in range(3, len(lags))]
    assert summary.detections == [], summary.detections
    assert lowest.min() > 1.0 - 1e-4, lowest
    assert summary.metrics[MT_UPRIGHT] == 1.0
    summary, lags, lowest, _ = _fly_a_lagging_step(names=False)
    assert set(lags) == {0}
    assert lowest.max() < 0.1, lowest
    assert summary.detections and summary.detections[0].motor == 5, summary.detections


class JitteryPlantLink(CorePlantLink):
    """:class:`CorePlantLink` as a realtime plant on its own clock delivers it: the plant
    steps one period per tick, but on every 7th tick no new state has arrived (the loop sees
    the last one again) and on every 11th the plant stepped twice (a state skipped)."""

    def __init__(self, start: tuple[float, float, float]) -> None:
        super().__init__(start)
        self.frame = 0
        self.ticks = 0
        self.command = np.zeros(4)

    def send_motors(self, frame: int, time_us: int, speeds: Any, armed: bool) -> None:
        self.command = np.asarray(speeds, dtype=np.float64).copy()

    def _step(self) -> None:
        plant_tick_one(self.state, self.command, self.faults, self.model,
                       self.frame * self.substeps, 1200.0, self.substeps, self.scratch,
                       self.output)  # fmt: skip
        self.frame += 1

    def latest_state(self) -> PlantSample | None:
        self.ticks += 1
        if self.ticks % 7 == 0:
            return None
        self._step()
        if self.ticks % 11 == 0:
            self._step()
        return self._sample(self.frame)


def test_realtime_gaps_in_the_plant_s_states_are_no_rows_of_the_estimator() -> None:
    """Realtime, a repeated state reads zero acceleration and a skipped one twice the
    acceleration of a period: paired with one command they read a lost or a doubled rotor.
    The loop marks them (``ftc.FM_GAP``) and the estimator learns nothing from them: a
    take-off and hover with such gaps detects nothing (it detected a false fault before)."""
    config = FlightConfig(model=PELICAN, lockstep=False, duration_s=1.5, wait_method="sleep")
    link: Any = JitteryPlantLink((0.0, 0.0, 0.0))
    store = ParameterStore(PARAMETERS, None)
    store.set("FTC_MODE", FTC_MODES["reallocate"])
    gaps: list[bool] = []

    class Watcher:
        def on_tick(self, loop: FlightLoop, sample: PlantSample, time_us: int, fresh: bool) -> None:
            gaps.append(loop.state_gap)

    params = np.zeros(REFERENCE_PARAM_SIZE)
    params[2] = 2.0  # hover at 2 m: a take-off first
    loop = FlightLoop(config, link, store, ScriptedReference(REF_HOVER, params), Watcher())
    loop.clock = PunctualClock(config.period_us)
    summary = loop.run()
    expected = [tick % 7 == 0 or tick % 11 == 0 for tick in range(1, len(gaps) + 1)]
    assert gaps == expected
    assert summary.detections == [], summary.detections
    assert summary.metrics[MT_UPRIGHT] == 1.0


def test_a_scripted_flight_reads_its_params_file_and_flies_a_named_table_over_it(
    tmp_path: Path,
) -> None:
    """``--params-file`` and ``--gains`` together: the file's values (noise, seed, the
    controller), then the table's gains over them; the file was once ignored without a word."""
    path = tmp_path / "noisy.parm"
    path.write_text("SIM_SEED 7\nSIM_NOISE_POS 0.25\nSMC_TYPE 0\nSMC_Z_C 1.5\n")
    table6 = parameter_values(preset("table6", "regular"))
    for options, controller, z_c in (
        ([], 0, 1.5),
        (["--gains", "table6"], 0, table6["SMC_Z_C"]),
        (["--gains", "table6", "--controller", "cascaded"], 1, table6["SMC_Z_C"]),
    ):
        arguments = firmware.build_parser().parse_args(
            ["--trajectory", "helix", "--params-file", str(path), *options]
        )
        arguments.vehicle = "1"
        store = firmware._store(arguments)
        flown = (store.get("SIM_SEED"), store.get("SIM_NOISE_POS"), store.get("SMC_TYPE"))
        assert flown == (7, 0.25, controller), f"{options}: {flown}"
        # Parameters hold float32, as on the wire.
        assert store.get("SMC_Z_C") == np.float32(z_c), f"{options}: {store.get('SMC_Z_C')}"


def test_a_missing_params_file_exits_2_naming_it_with_or_without_a_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "missing.parm"
    for options in ([], ["--gains", "table2"]):
        with pytest.raises(SystemExit) as exited:
            firmware.main(["--trajectory", "hover", "--params-file", str(missing), *options])
        assert exited.value.code == 2
        assert f"--params-file {missing}" in capsys.readouterr().err
