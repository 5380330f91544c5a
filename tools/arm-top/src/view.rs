//! The screen of one arm: its [`Snapshot`] and its processes' CPU as ratatui tables. The
//! rate rows' cells are shared with the screen of several arms ([`crate::panels`]), so both
//! show a channel's row alike.

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Block, Borders, Paragraph, Row, Table};
use ratatui::Frame;

use crate::model::Snapshot;
use crate::procs::ProcCpu;

/// What the title line says.
#[derive(Debug, Clone)]
pub struct Header {
    /// The iceoryx2 domain watched.
    pub domain: String,
    /// Seconds since attaching.
    pub attached_s: f64,
}

/// The rates table's column names (the rows are [`rate_cells`]).
pub(crate) const RATE_HEADER: [&str; 6] = [
    "channel",
    "rate [Hz]",
    "samples",
    "absent",
    "window [ms]",
    "seq",
];

pub(crate) fn num(v: Option<f64>, prec: usize) -> String {
    v.map_or_else(|| "-".to_owned(), |x| format!("{x:.prec$}"))
}

/// Draws the whole screen.
pub fn draw(f: &mut Frame<'_>, h: &Header, s: &Snapshot, procs: &[ProcCpu]) {
    let [title, motion, rates, hops, faults, cpu, help] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(u16::from(s.motion.is_some())),
        Constraint::Length(5),
        Constraint::Length(8),
        Constraint::Length(3),
        Constraint::Min(3),
        Constraint::Length(1),
    ])
    .areas(f.area());
    let state = s.driver.as_str();
    let tick = s.last_seq.map_or_else(|| "-".to_owned(), |k| k.to_string());
    f.render_widget(
        Paragraph::new(format!(
            "arm-top · domain {} · driver: {state} · tick {tick} · attached {:.0} s",
            h.domain, h.attached_s
        ))
        .style(Style::default().add_modifier(Modifier::BOLD)),
        title,
    );
    if let Some(m) = &s.motion {
        f.render_widget(Paragraph::new(m.as_str()), motion);
    }
    draw_rates(f, s, rates);
    draw_hops(f, s, hops);
    draw_faults(f, s, faults);
    draw_cpu(f, procs, cpu);
    f.render_widget(Paragraph::new("q quits (read-only)"), help);
}

/// The cells of each channel's rate row: name, rate [Hz], samples, absent, window [ms], the
/// seqs covered (`a..=b`).
pub(crate) fn rate_cells(s: &Snapshot) -> Vec<[String; 6]> {
    // The rate with what it is computed from: the window's samples over its length, and
    // the seqs they cover (received + absent = their number).
    let window_ms = format!("{:.1}", s.window_s * 1e3);
    s.labels
        .channels
        .iter()
        .zip(s.rates_hz)
        .zip(s.windows)
        .map(|((n, r), w)| {
            [
                n.to_string(),
                format!("{r:.0}"),
                w.samples.to_string(),
                w.absent.to_string(),
                window_ms.clone(),
                w.seqs
                    .map_or_else(|| "-".to_owned(), |(a, b)| format!("{a}..={b}")),
            ]
        })
        .collect()
}

/// The sample rates per channel, over the last window.
fn draw_rates(f: &mut Frame<'_>, s: &Snapshot, rates: Rect) {
    let rate_rows = rate_cells(s).into_iter().map(Row::new);
    f.render_widget(
        Table::new(
            rate_rows,
            [
                Constraint::Length(16),
                Constraint::Length(10),
                Constraint::Length(8),
                Constraint::Length(7),
                Constraint::Length(11),
                Constraint::Length(24),
            ],
        )
        .header(Row::new(RATE_HEADER))
        .block(
            Block::default()
                .borders(Borders::TOP)
                .title("samples, last window"),
        ),
        rates,
    );
}

/// The hop and loop latencies of the last second.
fn draw_hops(f: &mut Frame<'_>, s: &Snapshot, hops: Rect) {
    let hop_rows = s.labels.hops.iter().zip(s.spans).map(|(name, sp)| {
        Row::new([
            name.to_string(),
            num(sp.map(|x| x.p50_us), 1),
            num(sp.map(|x| x.p99_us), 1),
            num(sp.map(|x| x.max_us), 1),
        ])
    });
    f.render_widget(
        Table::new(
            hop_rows,
            [
                Constraint::Length(24),
                Constraint::Length(10),
                Constraint::Length(10),
                Constraint::Length(10),
            ],
        )
        .header(Row::new(["span", "p50 [µs]", "p99 [µs]", "max [µs]"]))
        .block(
            Block::default()
                .borders(Borders::TOP)
                .title("latency, last second"),
        ),
        hops,
    );
}

/// Deadline misses and absent samples since attaching.
fn draw_faults(f: &mut Frame<'_>, s: &Snapshot, faults: Rect) {
    let [m_s, m_e, m_c] = s.missing;
    f.render_widget(
        Paragraph::new(vec![Line::from(format!(
            "deadline misses {} · absent samples: sensor {m_s}, estimate {m_e}, command {m_c}",
            s.deadline_misses
        ))])
        .block(
            Block::default()
                .borders(Borders::TOP)
                .title("since attaching"),
        ),
        faults,
    );
}

/// CPU use of the domain's processes.
fn draw_cpu(f: &mut Frame<'_>, procs: &[ProcCpu], cpu: Rect) {
    let cpu_rows = procs
        .iter()
        .map(|p| Row::new([p.name.clone(), p.pid.to_string(), num(p.cpu_pct, 1)]));
    f.render_widget(
        Table::new(
            cpu_rows,
            [
                Constraint::Length(24),
                Constraint::Length(10),
                Constraint::Length(10),
            ],
        )
        .header(Row::new(["process", "pid", "CPU [%]"]))
        .block(
            Block::default()
                .borders(Borders::TOP)
                .title("processes of the domain"),
        ),
        cpu,
    );
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::model::{DriverState, Labels, Span, Window};
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    #[test]
    fn the_screen_shows_rates_spans_faults_and_processes() {
        let mut t = Terminal::new(TestBackend::new(90, 26)).unwrap();
        let snap = Snapshot {
            rates_hz: [1000.0, 999.0, 998.0],
            window_s: 1.0,
            windows: [
                Window {
                    samples: 1000,
                    seqs: Some((3712, 4711)),
                    absent: 0,
                },
                Window::default(),
                Window::default(),
            ],
            spans: [
                Some(Span {
                    p50_us: 15.4,
                    p99_us: 40.5,
                    max_us: 90.8,
                }),
                None,
                None,
                None,
                None,
            ],
            deadline_misses: 3,
            missing: [0, 2, 0],
            driver: DriverState::Safe,
            last_seq: Some(4711),
            labels: Labels::default(),
            motion: Some("motion: goal 1 running · 25 % of its reference".into()),
        };
        let procs = [ProcCpu {
            name: "arm-estimator".into(),
            pid: 77,
            cpu_pct: Some(2.5),
        }];
        let h = Header {
            domain: "arm".into(),
            attached_s: 3.0,
        };
        t.draw(|f| draw(f, &h, &snap, &procs)).unwrap();
        let buf = t.backend().buffer();
        let text: String = (0..buf.area.height)
            .map(|y| {
                (0..buf.area.width)
                    .map(|x| buf[(x, y)].symbol())
                    .collect::<String>()
                    + "\n"
            })
            .collect();
        for want in [
            "driver: SAFE STATE",
            "tick 4711",
            "arm/sensor",
            "1000",
            "3712..=4711",
            "1000.0",
            "driver → estimator",
            "15.4",
            "90.8",
            "deadline misses 3",
            "estimate 2",
            "arm-estimator",
            "2.5",
            "goal 1 running · 25 %",
        ] {
            assert!(text.contains(want), "{want:?} missing in\n{text}");
        }
    }
}
