"""The fault-tolerance envelope (``gcs_tools.envelope``, ``gcs envelope``).

Covers the batched multi-section search on synthetic pass functions whose edges are known
(found to the resolution, one evaluation call per round for every case, non-monotone cases
reported), the pass criterion on hand-made metrics, the scenarios' fault schedules, and the
envelope of one scenario against direct flights (B = 1) at the found magnitude (passes) and
1 % above it (fails). The same check against the firmware flown in lockstep is in
``tests/e2e/test_envelope_firmware.py``. Also the analytic bounds of ``gcs_tools.authority``
(rotor headroom, per-channel authority) on figures worked by hand.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.core import faults
from firmware_sim.core.errors import ConfigError
from firmware_sim.core.ftc import FTC_MODES
from firmware_sim.core.gains import PRESETS, preset
from firmware_sim.core.model import PELICAN
from firmware_sim.core.sim import (
    MT_MAX_POSITION_ERROR,
    MT_SETTLED_TICKS,
    MT_SQUARED_POSITION_ERROR,
    MT_UPRIGHT,
    new_metrics,
)
from gcs_tools import authority, cli, envelope, envelope_cli
from gcs_tools.cli import build_parser
from gcs_tools.envelope import (
    ALL_SCENARIOS,
    FAULT_MODELS,
    SCENARIOS,
    EnvelopeCase,
    GainSet,
    HelixFlight,
    SearchOptions,
    TrackingCriterion,
    compute_envelope,
    fly_case,
    markdown_table,
    multisection_search,
    scenario,
)
from gcs_tools.errors import GcsUsageError

REPO = Path(__file__).resolve().parents[2]


class Threshold:
    """A synthetic monotone pass function per case, counting its calls."""

    def __init__(self, edges: list[float]) -> None:
        self.edges = np.asarray(edges)
        self.calls: list[int] = []

    def __call__(self, magnitudes: np.ndarray, owners: np.ndarray) -> np.ndarray:
        self.calls.append(magnitudes.size)
        return np.asarray(magnitudes <= self.edges[owners])


@pytest.mark.parametrize("candidates", [1, 3, 7])
def test_search_finds_every_edge_to_the_resolution(candidates: int) -> None:
    edges = [0.31415, 0.0625, 0.999, 0.5001, 0.17]
    threshold = Threshold(edges)
    options = SearchOptions(resolution=0.002, grid_points=17, candidates=candidates)
    results, rounds = multisection_search(threshold, len(edges), options)
    for edge, result in zip(edges, results, strict=True):
        assert result.tolerated is not None and result.first_failure is not None
        assert result.tolerated <= edge < result.first_failure, (
            f"edge {edge}: bracket [{result.tolerated}, {result.first_failure}] misses it"
        )
        assert result.bracket <= 0.002 + 1e-12, f"edge {edge}: bracket {result.bracket} > 0.002"
        assert result.non_monotone == (), f"edge {edge}: monotone case reported {result}"
    # 1/16 wide after the grid, divided by candidates + 1 per round until <= 0.002.
    expected_rounds = 1 + math.ceil(math.log(0.0625 / 0.002) / math.log(candidates + 1))
    assert rounds == expected_rounds == len(threshold.calls), (
        f"{rounds} rounds and {len(threshold.calls)} calls, expected {expected_rounds}"
    )
    assert threshold.calls[0] == 17 * len(edges), f"first round evaluated {threshold.calls[0]}"


def test_automatic_candidates_give_every_worker_a_flight() -> None:
    threshold = Threshold([0.31415])
    (result,), rounds = multisection_search(threshold, 1, SearchOptions(workers=4))
    assert threshold.calls[1:] == [4] * (rounds - 1), f"flights per round {threshold.calls}"
    assert result.tolerated is not None and result.tolerated <= 0.31415
    assert SearchOptions(workers=2).per_bracket(20) == 1, "20 open brackets fill 2 workers"


def test_search_reports_the_ends_of_the_interval() -> None:
    # Fails at 0 (even the healthy vehicle fails), passes everywhere, fails just above 0.
    results, _ = multisection_search(Threshold([-1.0, 2.0, 0.0005]), 3)
    fails_at_zero, passes_all, tiny = results
    assert fails_at_zero.tolerated is None and fails_at_zero.first_failure == 0.0
    assert passes_all.tolerated == 1.0 and passes_all.first_failure is None
    assert tiny.tolerated == 0.0 and tiny.first_failure is not None
    assert tiny.first_failure <= 0.002, f"edge 0.0005 found at {tiny.first_failure}"


def test_search_reports_non_monotone_cases_and_keeps_the_first_edge() -> None:
    # Passes below 0.3 and again on [0.5, 0.6]: the grid sees 0.5 and 0.5625 pass.
    def evaluate(magnitudes: np.ndarray, owners: np.ndarray) -> np.ndarray:
        return np.asarray((magnitudes <= 0.3) | ((magnitudes >= 0.5) & (magnitudes <= 0.6)))

    (result,), _ = multisection_search(evaluate, 1)
    assert result.tolerated is not None and result.tolerated <= 0.3 < (result.first_failure or 0)
    assert result.non_monotone == (0.5, 0.5625), f"non-monotone magnitudes {result.non_monotone}"


def test_search_options_reject_nonsense() -> None:
    for bad in (
        {"resolution": 0.0},
        {"grid_points": 1},
        {"candidates": -1},
        {"low": 0.5, "high": 0.4},
    ):
        with pytest.raises(ConfigError):
            SearchOptions(**bad)  # type: ignore[arg-type]


def metrics_row(upright: float, max_error: float, settled: float = 100.0) -> np.ndarray:
    row = new_metrics(1)[0]
    row[MT_UPRIGHT] = upright
    row[MT_MAX_POSITION_ERROR] = max_error
    row[MT_SQUARED_POSITION_ERROR] = max_error**2 * settled
    row[MT_SETTLED_TICKS] = settled
    return row


def test_criterion_needs_upright_close_finite_and_settled() -> None:
    criterion = TrackingCriterion(max_error_m=3.0)
    rows = np.stack(
        [
            metrics_row(1.0, 1.49),  # the fault-free helix
            metrics_row(1.0, 3.0),  # on the limit
            metrics_row(1.0, 3.01),  # too far
            metrics_row(0.0, 1.49),  # close but tilted past 1.2 rad at some tick
            metrics_row(1.0, math.nan),  # diverged numerically
            metrics_row(1.0, 0.0, settled=0.0),  # flew less than the settle time
        ]
    )
    verdicts = criterion.passes(rows).tolist()
    assert verdicts == [True, True, False, False, False, False], f"verdicts {verdicts}"
    with pytest.raises(ConfigError):
        TrackingCriterion(max_error_m=0.0)


def test_scenarios_schedule_the_papers_faults() -> None:
    vector = scenario("pair-m2-40").vector("speed", 0.55)
    expected = faults.fault_vector(
        [faults.parse_fault("motor2:speed:0.4@20"), faults.parse_fault("motor1:speed:0.55@40")]
    )
    assert np.array_equal(vector, expected), f"pair-m2-40 at 0.55: {vector}"
    supply = scenario("all").vector("speed", 0.55)
    assert np.array_equal(supply, faults.fault_vector([faults.parse_fault("supply:0.55@40")]))
    thrust = scenario("all").vector("thrust", 0.3)
    assert np.array_equal(thrust, faults.fault_vector([faults.parse_fault("all:thrust:0.3@40")]))
    with pytest.raises(ConfigError, match="pair-m2-40"):
        scenario("motor3")
    with pytest.raises(ConfigError, match="speed"):
        scenario("pair").vector("voltage", 0.1)


def test_envelope_matches_direct_flights_at_and_above_the_found_magnitude() -> None:
    # Regular SMC, Table 2, motor 2 at 20 s: it falls beyond ~17.5 % (its roll switching gain
    # k = 0.916 N covers the roll demand up to 14.7 %). 30 s flights keep the test short.
    case = EnvelopeCase(GainSet("table2", preset("table2", "regular")), scenario("motor2"), "speed")
    flight = HelixFlight(duration_s=30.0)
    table = compute_envelope([case], flight)
    (row,) = table.rows
    found = row.result.tolerated
    assert found is not None and row.result.first_failure is not None
    assert 0.147 <= found <= 0.25, f"regular Table 2 tolerates {found} of motor 2 speed"
    assert row.result.bracket <= 0.002, f"bracket {row.result.bracket}"
    passes, metrics = fly_case(case, found, flight)
    assert passes, f"direct flight at the found {found:.4f} fails: {metrics}"
    assert metrics[MT_MAX_POSITION_ERROR] == row.error_at_tolerated_m, (
        f"direct flight's max error {metrics[MT_MAX_POSITION_ERROR]} differs from the "
        f"envelope's {row.error_at_tolerated_m} at the same magnitude"
    )
    above, metrics_above = fly_case(case, found + 0.01, flight)
    assert not above, f"direct flight 1 % above the found {found:.4f} passes: {metrics_above}"
    text = markdown_table(table)
    assert f"| regular | table2 | {100 * found:.1f} % |" in text, text


def test_cli_copies_of_the_library_names_agree(capsys: pytest.CaptureFixture[str]) -> None:
    # gcs imports envelope_cli for every command, so it keeps copies instead of importing numba.
    assert tuple(PRESETS) == envelope_cli.PRESET_NAMES
    assert envelope_cli.FAULT_MODEL_NAMES == FAULT_MODELS
    titles = {name: text.replace("%%", "%") for name, text in envelope_cli.SCENARIO_HELP.items()}
    assert titles == {s.name: s.title for s in ALL_SCENARIOS}
    assert list(titles)[: envelope_cli.DEFAULT_SCENARIO_COUNT] == [s.name for s in SCENARIOS]
    assert tuple(FTC_MODES) == envelope_cli.FTC_MODE_NAMES
    with pytest.raises(SystemExit):
        build_parser().parse_args(["envelope", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    for quoted in (
        f"(default {TrackingCriterion().max_error_m:g})",
        f"(default {TrackingCriterion().settle_s:g})",
        f"(default {HelixFlight().duration_s:g})",
        f"(default {SearchOptions().resolution:g})",
        f"(default {SearchOptions().grid_points})",
        f"(default {SearchOptions().candidates}:",
    ):
        assert quoted in help_text, f"gcs envelope --help does not quote {quoted}"


def test_gain_sets_from_a_parm_file_equal_the_preset(tmp_path: Path) -> None:
    sets, rates = envelope_cli.load_gain_sets([str(REPO / "params" / "table6-regular.parm")], None)
    (gain_set,) = sets
    assert gain_set.controller == "regular", f"SMC_TYPE of the file gave {gain_set.controller}"
    # The file holds the regular SMC's gains only; the rest keeps the parameter defaults.
    assert gain_set.gains.regular == preset("table6", "regular").regular, gain_set.gains.regular
    assert rates == {"LOOP_RATE_HZ": 400.0, "SIM_RATE_HZ": 1200.0}
    both, _ = envelope_cli.load_gain_sets(["table2"], ["regular", "cascaded"])
    assert [s.controller for s in both] == ["regular", "cascaded"]
    with pytest.raises(GcsUsageError, match="table7"):
        envelope_cli.load_gain_sets(["table7"], None)
    bad = tmp_path / "bad.parm"
    bad.write_text("SMC_RLL_K -5\n")
    with pytest.raises(ConfigError, match="SMC_RLL_K"):
        envelope_cli.load_gain_sets([str(bad)], None)


# --- analytic bounds (gcs_tools.authority) -------------------------------------------------------


def test_headroom_bound_is_hover_over_maximum_speed() -> None:
    hover = PELICAN.hover_motor_speed()  # 212.6 rad/s
    gains = preset("table2", "cascaded")
    for name in ("motor1", "pair", "all"):
        bound = authority.scenario_bound(scenario(name), "speed", gains)
        assert bound.headroom is not None
        assert abs(bound.headroom - (1.0 - hover / 523.0)) < 2e-5, f"{name}: {bound}"
    thrust = authority.scenario_bound(scenario("motor2"), "thrust", gains)
    assert thrust.headroom is not None
    assert abs(thrust.headroom - (1.0 - (hover / 523.0) ** 2)) < 2e-5, f"thrust: {thrust}"


def test_authority_bound_of_the_regular_roll_channel() -> None:
    # k_φ = 0.916 N against T_h((1 − f)⁻² − 1), T_h = 2.45 N: f ≤ 1 − 1/√(1 + 0.916/2.45).
    closed = authority.single_motor_bound(0.916, "speed")
    assert abs(closed - 0.14685) < 1e-4, f"closed form {closed}"
    bound = authority.scenario_bound(scenario("motor2"), "speed", preset("table2", "regular"))
    assert bound.binding == "roll" and bound.authority is not None
    assert abs(bound.authority - closed) < 2e-5, f"scan {bound.authority} vs closed {closed}"
    # Motor 2 at 40 % alone needs 2.45·(0.6⁻² − 1) = 4.36 N of roll: nothing is tolerated.
    fixed = authority.scenario_bound(scenario("pair-m2-40"), "speed", preset("table2", "regular"))
    assert fixed.authority is None and fixed.binding == "roll", f"{fixed}"


def test_cascaded_authority_adds_the_inner_proportional_part() -> None:
    # Table 2 roll: k_inner 13 + (I_x/l)·c_inner·k_outer = 13 + 0.03375·10·4 = 14.35 N.
    values = authority.steady_authority(preset("table2", "cascaded"))
    assert abs(values[1] - 14.35) < 1e-9, f"cascaded Table 2 authority {values}"
    assert abs(values[0] - (15.0 + 1.0 * 16.0 * 4.0)) < 1e-9, f"z authority {values[0]}"


# --- the command line ---------------------------------------------------------------------------


def test_gcs_envelope_writes_table_json_and_heat_map(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report, picture = tmp_path / "envelope.json", tmp_path / "envelope.png"
    status = cli.main(
        [
            "envelope", "--controller", "regular", "--gains", "table2", "--scenario", "motor2",
            "--duration", "25", "--json", str(report), "--heatmap", str(picture),
            "--heatmap-steps", "3",
        ]
    )  # fmt: skip
    printed = capsys.readouterr()
    assert status == 0, f"gcs envelope exited {status}: {printed.err}"
    (row,) = json.loads(report.read_text())["rows"]
    assert row["controller"] == "regular" and row["scenario"] == "motor2", row
    assert 0.147 <= row["tolerated"] < row["first_failure"] <= row["tolerated"] + 0.002, row
    assert f"| regular | table2 | {100 * row['tolerated']:.1f} % |" in printed.out, printed.out
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", "the heat map is not a PNG"


@pytest.mark.parametrize(
    ("arguments", "named"),
    [
        (["--gains", "table7"], "table7"),
        (["--max-error", "-1"], "-1"),
        (["--scenario", "motor3"], "motor3"),
        (["--gains", "missing.parm"], "missing.parm"),
    ],
)
def test_gcs_envelope_rejects_bad_input_with_a_message(
    arguments: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    status = cli.main(["envelope", *arguments])
    err = capsys.readouterr().err
    assert status in (cli.EXIT_USAGE, cli.EXIT_FAILED), f"exit {status} for {arguments}: {err}"
    assert named in err, f"the message does not name {named!r}: {err}"


# --- the latency axis ---------------------------------------------------------------------------


def test_latency_grid_is_fine_at_first_and_ends_at_the_largest_delay() -> None:
    grid = envelope.latency_grid(400)
    assert list(grid[:5]) == [0, 1, 2, 3, 4] and grid[-1] == 400, grid
    assert np.all(np.diff(grid) > 0), f"grid not increasing: {grid}"
    assert list(envelope.latency_grid(5)) == [0, 1, 2, 3, 4, 5]


def test_latency_search_finds_the_tick_edge_and_agrees_with_direct_flights() -> None:
    flight = HelixFlight(duration_s=15.0)
    criterion = TrackingCriterion()
    gain_set = GainSet("table2", preset("table2", "cascaded"))
    cases = envelope.latency_cases([gain_set], ("none",), envelope.DELAY_PATHS)
    table = envelope.compute_latency(cases, flight, criterion, max_ticks=40, workers=2)
    for row in table.rows:
        assert row.tolerated is not None and row.first_failure == row.tolerated + 1, row
        for delay, expected in ((row.tolerated, True), (row.first_failure, False)):
            on_state = row.case.path == "state"
            delays_state = np.array([delay if on_state else 0])
            delays_command = np.array([0 if on_state else delay])
            metrics = flight.fly(
                gain_set.gains.to_vector()[None],
                faults.no_faults(1),
                criterion.settle_s,
                delays_state,
                delays_command,
            )
            verdict = bool(criterion.passes(metrics)[0])
            assert verdict is expected, (
                f"{row.case.path} delay {delay} ticks: passes {verdict}, the search said "
                f"{expected} (tolerated {row.tolerated})"
            )
    text = envelope.latency_markdown(table)
    assert f"| cascaded | table2 | {envelope.latency_cell(table, table.rows[0])} |" in text, text


def test_latency_cases_refuse_unknown_faults_and_paths() -> None:
    gain_set = GainSet("table2", preset("table2", "cascaded"))
    with pytest.raises(ConfigError, match="faults 'some' is not one of none, paper"):
        envelope.LatencyCase(gain_set, "some")
    with pytest.raises(ConfigError, match="delay path 'motor' is not one of state, command"):
        envelope.LatencyCase(gain_set, "none", "motor")


def test_gcs_envelope_latency_writes_ticks_and_ms(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report = tmp_path / "latency.json"
    status = cli.main(
        [
            "envelope", "--latency", "--gains", "table2", "--duration", "12",
            "--max-delay-ticks", "12", "--json", str(report),
        ]
    )  # fmt: skip
    printed = capsys.readouterr()
    assert status == 0, f"gcs envelope --latency exited {status}: {printed.err}"
    rows = json.loads(report.read_text())["rows"]
    assert [(r["faults"], r["delay_on"]) for r in rows] == [("none", "state"), ("paper", "state")]
    for row in rows:
        assert row["tolerated_ms"] == 2.5 * row["tolerated_ticks"], row
    assert "Delay on the **state the controller sees**" in printed.out, printed.out


@pytest.mark.parametrize(
    ("arguments", "named"),
    [
        (["--latency", "--scenario", "pair"], "--scenario searches fault magnitudes"),
        (["--latency", "--max-delay-ticks", "401"], "--max-delay-ticks 401 is not in 1..400"),
        (["--max-delay-ticks", "5"], "--delay-on and --max-delay-ticks go with --latency"),
        (["--latency", "--delay-on", "motors"], "motors"),
    ],
)
def test_gcs_envelope_latency_rejects_bad_input_with_a_message(
    arguments: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    try:
        status = cli.main(["envelope", *arguments])
    except SystemExit as exited:
        status = int(exited.code or 0)
    err = capsys.readouterr().err
    assert status in (cli.EXIT_USAGE, cli.EXIT_FAILED, 2), f"exit {status} for {arguments}: {err}"
    assert named in err, f"the message does not name {named!r}: {err}"


def test_total_loss_scenario_is_one_pass_fail_flight() -> None:
    cases = envelope.envelope_cases([GainSet("table2", preset("table2", "cascaded"))],
                                    [envelope.scenario("motor1-total")])  # fmt: skip
    table = compute_envelope(cases, HelixFlight(duration_s=45.0))
    row = table.rows[0]
    assert table.flights == 1 and row.result.evaluations == 1, f"{table.flights} flights"
    assert row.result.tolerated is None, "passive cascaded survived the loss of motor 1"
    assert "| cascaded | table2 | fails |" in markdown_table(table), markdown_table(table)


def test_ramp_and_intermittent_scenarios_schedule_shaped_faults() -> None:
    active = np.empty(faults.ACTIVE_SIZE)
    ramp = envelope.scenario("ramp").vector("speed", 0.5)
    faults.active_faults_one(ramp, 45.0, active)
    assert abs(active[0] - 0.25) < 1e-12, f"ramp to 50 % over 10 s at 45 s: {active[0]}"
    intermittent = envelope.scenario("intermittent").vector("thrust", 0.5)
    faults.active_faults_one(intermittent, 41.5, active)
    assert active[faults.MOTOR_COUNT] == 0.0, f"intermittent off-phase at 41.5 s: {active}"
    faults.active_faults_one(intermittent, 42.2, active)
    assert active[faults.MOTOR_COUNT] == 0.5, f"intermittent on-phase at 42.2 s: {active}"


def test_ftc_mode_is_checked() -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["envelope", "--ftc", "active"])
    with pytest.raises(ConfigError, match="FTC mode 'active' is not one of passive"):
        HelixFlight(ftc_mode="active")


def test_ftc_settings_reach_every_flight_and_noise_flies_once_per_seed() -> None:
    """``--ftc-param`` (``HelixFlight.ftc_settings``) and ``--noise``/``--seeds``
    (``detection.fly_cases``): the configuration flown carries the setting, each seed flies its
    own noise, and the detection rows say which seed they are."""
    from firmware_sim.core.ftc import FC_PERSISTENCE
    from gcs_tools import detection

    flight = HelixFlight(duration_s=3.0, ftc_settings={"persistence_s": 0.2})
    assert flight.ftc_configuration()[FC_PERSISTENCE] == 0.2
    with pytest.raises(ConfigError, match=r"persistence -1\.0"):
        HelixFlight(ftc_settings={"persistence_s": -1.0})
    gain_set = envelope.GainSet("table2", preset("table2", "cascaded"))
    noise = detection.SensorNoise(0.002, 0.002, 0.0005, 0.001)
    flown = detection.fly_cases([gain_set], detection.FAULT_FREE_FLIGHTS[:1], flight, noise, (4, 5))
    assert [seed for _, _, seed, *_ in flown] == [4, 5]
    first, second = (record["state"] for *_, record, _ in flown)
    assert not np.array_equal(first, second), "seeds 4 and 5 flew the same flight"
    rows = detection.detection_rows(
        [gain_set], flight, detection.FAULT_FREE_FLIGHTS[:1], noise, (4, 5)
    )
    assert [row.seed for row in rows] == [4, 5] and not any(row.false_alarm for row in rows)
    text = detection.detection_markdown(rows, flight, noise)
    assert "| cascaded | table2 | fault-free helix | 2 | 0 |" in text, text
    assert "seeds 4-5" in text and "persistence_s 0.2" in text, text
    reallocating = HelixFlight(ftc_mode="reallocate", ftc_settings={"persistence_s": 0.2})
    assert reallocating.ftc_settings_text() == (
        "defaults of `core.ftc.ftc_config` but persistence_s 0.2"
    )
    assert HelixFlight().ftc_settings_text() == "defaults of `core.ftc.ftc_config`"
