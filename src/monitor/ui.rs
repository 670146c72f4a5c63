//! The terminal UI: one frame drawn from a [`MonitorState`]. Pure with respect to I/O: it
//! writes into ratatui's `Frame` only, so tests draw it on `TestBackend`.

use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Chart, Dataset, Gauge, GraphType, Paragraph};

use super::state::{MonitorState, method_name};
use pmc_model::MOTOR_NAMES;
use pmc_rt::{TelemetrySample, path_state_name};

/// Colour of a motor in the warning state, and of the status line then.
const WARN: Color = Color::Red;
const OK: Color = Color::Green;

/// Draws the whole monitor: header, one panel per motor, the tau_max plot, the status line.
pub fn render(frame: &mut Frame, state: &MonitorState) {
    let [header, motors, plot, status] = Layout::vertical([
        Constraint::Length(3),
        Constraint::Length(4 * 4),
        Constraint::Min(5),
        Constraint::Length(1),
    ])
    .areas(frame.area());
    render_header(frame, header, state);
    let rows = Layout::vertical([Constraint::Length(4); 4]).split(motors);
    for j in 0..4 {
        render_motor(frame, rows[j], state, j);
    }
    render_plot(frame, plot, state);
    render_status(frame, status, state);
}

fn render_header(frame: &mut Frame, area: Rect, state: &MonitorState) {
    let lines = match state.latest() {
        Some(s) => {
            let table = if s.table_id == 0 {
                "table none (holding)".to_string()
            } else {
                format!(
                    "table 0x{:016x} {} {} Hz, cycle {} t {:.3} s",
                    s.table_id,
                    method_name(s.method),
                    s.frequency_hz,
                    s.table_cycle,
                    s.t_cycle_s
                )
            };
            vec![
                Line::from(format!("{}: tick {} {table}", state.service(), s.tick)),
                Line::from(format!(
                    "deadline misses {} | CAN errors {} bad frames {} | frames sent {} \
                     received {} | missed samples {} | executor dropped {}",
                    s.deadline_misses,
                    s.can_errors,
                    s.bad_frames,
                    s.frames_sent,
                    s.frames_received,
                    state.missed_samples(),
                    s.telemetry_dropped
                )),
                speed_line(s),
            ]
        }
        None => vec![Line::from(state.service().to_string())],
    };
    frame.render_widget(Paragraph::new(lines), area);
}

/// The operator's speed: the override K (`pmc ctl override K`), the rate the table's time runs
/// at now, and where the playback is along the path; yellow off the schedule.
fn speed_line(s: &TelemetrySample) -> Line<'static> {
    let path = path_state_name(s.path_state);
    let style = if s.path_state == pmc_proto::telemetry::PATH_ON_SCHEDULE {
        Style::new()
    } else {
        Style::new().fg(Color::Yellow)
    };
    Line::from(vec![
        Span::raw(format!(
            "speed override K {:.2} | rate {:.2} x real time | path ",
            s.speed_override, s.speed_rate
        )),
        Span::styled(path.to_string(), style),
        Span::raw(format!(" | s {:.4}", s.path_s)),
    ])
}

fn render_motor(frame: &mut Frame, area: Rect, state: &MonitorState, j: usize) {
    let m = &state.motors()[j];
    let warn = state.motor_warning(j);
    let colour = if warn { WARN } else { OK };
    let title_style = if warn {
        Style::new().fg(WARN).add_modifier(Modifier::BOLD)
    } else {
        Style::new()
    };
    let title = if warn {
        format!(" {} WARN ", MOTOR_NAMES[j])
    } else {
        format!(" {} ", MOTOR_NAMES[j])
    };
    let block = Block::bordered()
        .title(Line::from(title).style(title_style))
        .border_style(Style::new().fg(if warn { WARN } else { Color::Reset }));
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let [bar, numbers] =
        Layout::vertical([Constraint::Length(1), Constraint::Length(1)]).areas(inner);
    let gauge = Gauge::default()
        .ratio(m.load_ratio())
        .label(format!(
            "|tau| {:.2} / {:.2} N m",
            m.tau_actual_nm.abs(),
            m.peak_nm
        ))
        .gauge_style(Style::new().fg(colour));
    frame.render_widget(gauge, bar);
    let least = |v: f64| {
        if v.is_finite() {
            format!("{v:.2}")
        } else {
            "-".to_string()
        }
    };
    let text = Line::from(vec![
        Span::styled(
            format!(
                "margin {:.2} N m {:.1} %",
                finite(m.margin_nm),
                m.margin_percent()
            ),
            Style::new().fg(colour),
        ),
        Span::raw(format!(
            " | least cycle {} last {} start {} N m | ff {:.2} drive {:.2} N m | err {:.4} rad",
            least(m.least_cycle_nm),
            least(m.least_last_cycle_nm),
            least(m.least_start_nm),
            m.tau_ff_nm,
            m.tau_actual_nm,
            m.tracking_error_rad
        )),
    ]);
    frame.render_widget(Paragraph::new(text), numbers);
}

fn finite(v: f64) -> f64 {
    if v.is_finite() { v } else { 0.0 }
}

fn render_plot(frame: &mut Frame, area: Rect, state: &MonitorState) {
    let history = state.tau_max_history();
    let points: Vec<(f64, f64)> = history
        .iter()
        .enumerate()
        .map(|(i, &v)| (i as f64, finite(v)))
        .collect();
    let peak = state
        .motors()
        .iter()
        .map(|m| m.peak_nm)
        .fold(0.0f64, f64::max)
        .max(1e-3);
    let threshold: Vec<(f64, f64)> = vec![
        (0.0, peak * (1.0 - state.warning_fraction())),
        (
            history.len().max(1) as f64,
            peak * (1.0 - state.warning_fraction()),
        ),
    ];
    let datasets = vec![
        Dataset::default()
            .name("tau_max")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::Cyan))
            .data(&points),
        Dataset::default()
            .name("warning")
            .marker(Marker::Dot)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::Yellow))
            .data(&threshold),
    ];
    let chart = Chart::new(datasets)
        .block(Block::bordered().title(" tau_max = max |tau_actual| (N m), last ticks "))
        .x_axis(Axis::default().bounds([0.0, history.len().max(1) as f64]))
        .y_axis(
            Axis::default()
                .bounds([0.0, peak])
                .labels(["0".to_string(), format!("{peak:.1}")]),
        );
    frame.render_widget(chart, area);
}

fn render_status(frame: &mut Frame, area: Rect, state: &MonitorState) {
    let (text, style) = if state.is_waiting() {
        (
            format!("waiting for telemetry on {}", state.service()),
            Style::new().fg(Color::Yellow),
        )
    } else if state.warning() {
        let names: Vec<&str> = (0..4)
            .filter(|&j| state.motor_warning(j))
            .map(|j| MOTOR_NAMES[j])
            .collect();
        (
            format!(
                "WARN: margin under {:.0} % of peak on {}",
                100.0 * state.warning_fraction(),
                names.join(", ")
            ),
            Style::new().fg(Color::Black).bg(WARN),
        )
    } else {
        ("OK".to_string(), Style::new().fg(OK))
    };
    let line = Line::from(vec![Span::styled(text, style), Span::raw("  (q quits)")]);
    frame.render_widget(Paragraph::new(line), area);
}

#[cfg(test)]
mod tests {
    use super::*;
    use pmc_config::CellConfig;
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    fn cell() -> CellConfig {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("rt-config/cell.toml");
        CellConfig::load(&path).unwrap()
    }

    fn draw(state: &MonitorState) -> (String, ratatui::buffer::Buffer) {
        let mut terminal = Terminal::new(TestBackend::new(140, 40)).unwrap();
        terminal.draw(|f| render(f, state)).unwrap();
        let buf = terminal.backend().buffer().clone();
        let text = (0..buf.area.height)
            .map(|y| {
                (0..buf.area.width)
                    .map(|x| buf[(x, y)].symbol())
                    .collect::<String>()
            })
            .collect::<Vec<_>>()
            .join("\n");
        (text, buf)
    }

    #[test]
    fn the_header_shows_the_override_the_rate_and_the_path_state_by_name() {
        let mut state = MonitorState::new(&cell(), "pmc/x/telemetry");
        state.push(&TelemetrySample {
            tick: 1,
            table_id: 7,
            speed_override: 0.5,
            speed_rate: 0.25,
            path_state: pmc_proto::telemetry::PATH_OVERRIDE_RAMP,
            path_s: 0.125,
            peak_torque_nm: [3.8; 4],
            ..TelemetrySample::default()
        });
        let (text, buf) = draw(&state);
        let line = "speed override K 0.50 | rate 0.25 x real time | path override ramp | s 0.1250";
        assert!(text.contains(line), "{text}");
        let row: u16 = text.lines().position(|l| l.contains(line)).unwrap() as u16;
        let x = text
            .lines()
            .nth(row.into())
            .unwrap()
            .find("override ramp")
            .unwrap() as u16;
        assert_eq!(buf[(x, row)].fg, Color::Yellow);
        for (code, name) in [
            (pmc_proto::telemetry::PATH_ON_SCHEDULE, "on schedule"),
            (pmc_proto::telemetry::PATH_STOPPING, "stopping"),
            (pmc_proto::telemetry::PATH_STOPPED, "stopped on path"),
            (pmc_proto::telemetry::PATH_RESUMING, "resuming"),
            (
                pmc_proto::telemetry::PATH_STOP_AT_CYCLE_END,
                "stop at cycle end",
            ),
            (pmc_proto::telemetry::PATH_MOTION_DONE, "motion done"),
        ] {
            let mut state = MonitorState::new(&cell(), "pmc/x/telemetry");
            state.push(&TelemetrySample {
                path_state: code,
                speed_override: 1.0,
                speed_rate: 1.0,
                ..TelemetrySample::default()
            });
            let (text, _) = draw(&state);
            assert!(
                text.contains(&format!("rate 1.00 x real time | path {name} |")),
                "{name}: {text}"
            );
        }
        // Every motor panel still fits below the three header lines.
        assert!(text.contains("psi_2R"), "{text}");
    }
}
