//! The screen of several arms (one domain each): every arm is visible, in one of two
//! layouts chosen by the terminal's size, or the screen says the terminal is too small for them.
//!
//! Both layouts keep the one-arm screen's rate rows ([`crate::view`]): a line starting with
//! the channel's name, then `rate samples absent window_ms a..=b` (the columns line up
//! across arms), so whatever reads that screen's rows reads each arm's. An arm's lines run
//! from the line naming it to the line before the next arm's.
//!
//! Panels: a title, the columns' names, per arm a block, and the help line. On 80 columns
//! with four processes a block takes 6 lines (2 arms from 80x15, 3 from 80x21):
//!
//! ```text
//! arm-top · 2 arms · attached 12 s
//! channel      rate [Hz] samples absent window [ms] seq
//! arm-left · domain topa0 · driver: running · tick 4711 ───────────────────────
//! arm/sensor   1000      1000    0      1000.0      3712..=4711
//! arm/estimate 1000      1000    0      1000.0      3712..=4711
//! arm/command  1000      1000    0      1000.0      3712..=4711
//! deadline misses 0 · absent samples 0/0/0 · CPU [%] arm-driver-sim 12.1
//! arm-estimator 5.0 · arm-controller 4.2 · arm-record 2.0
//! arm-right · domain topa1 · …
//! ```
//!
//! Compact: 3 lines per arm (8 arms on 80x24), the rate rows with the arm's name, driver
//! state, deadline misses and its processes' CPU (node names without `arm-`) to their
//! right; a title and the columns' names when lines are left over:
//!
//! ```text
//! arm/sensor   1000 1000 0   1000.0 4001..=5000 arm-left · running · misses 0
//! arm/estimate 1000 1000 0   1000.0 4001..=5000 CPU% driver-sim 12 · estimator 5
//! arm/command  1000 1000 0   1000.0 4001..=5000 controller 4 · record 2
//! ```
//!
//! The first that fits whole is drawn: panels, compact. Else the first that shows every
//! arm with its last lines cut (and ending in `…`, so the cut is seen): panels of 5 lines,
//! compact. Else the note, with the size the arms need.

use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Block, Borders, Paragraph, Row, Table, Wrap};
use ratatui::Frame;

use crate::model::Snapshot;
use crate::procs::ProcCpu;
use crate::view::{num, rate_cells};

/// One arm on the screen.
#[derive(Debug, Clone, Copy)]
pub struct ArmView<'a> {
    /// What it is called (its domain when nothing names it).
    pub name: &'a str,
    /// Its iceoryx2 domain.
    pub domain: &'a str,
    /// Its last window.
    pub snap: &'a Snapshot,
    /// Its processes' CPU over that window.
    pub procs: &'a [ProcCpu],
}

/// The panels' column header (the one-arm screen's).
const PANEL_HEADER: [&str; 6] = crate::view::RATE_HEADER;
/// The compact layout's, shorter.
const COMPACT_HEADER: [&str; 6] = ["channel", "Hz", "n", "abs", "ms", "seq"];
/// Lines of a panel at least: its title, three rate rows, one line of misses and CPU.
const PANEL_MIN: usize = 5;
/// Title, column header and help line of the panels.
const PANEL_CHROME: usize = 3;
/// The narrowest text column the compact layout gives an arm's name and state.
const MIN_INFO: usize = 12;

/// Which layout fits.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Fit {
    Panels,
    Compact,
    TooSmall(String),
}

/// Draws every arm of `arms` (watched for `attached_s` seconds).
pub fn draw_arms(f: &mut Frame<'_>, attached_s: f64, arms: &[ArmView<'_>]) {
    let area = f.area();
    let title = format!("arm-top · {} arms · attached {attached_s:.0} s", arms.len());
    match fit(area, arms) {
        Fit::Panels => draw_panels(f, area, &title, arms),
        Fit::Compact => draw_compact(f, area, &title, arms),
        Fit::TooSmall(why) => {
            let text = vec![Line::from(title), Line::from(why)];
            f.render_widget(Paragraph::new(text).wrap(Wrap { trim: false }), area);
        }
    }
}

/// The layout for `arms` on `area`: the one that shows everything of every arm, panels
/// first; else the one that shows every arm with some CPU cut (marked); else none.
fn fit(area: Rect, arms: &[ArmView<'_>]) -> Fit {
    let (w, h, k) = (
        usize::from(area.width),
        usize::from(area.height),
        arms.len(),
    );
    let panel_w = table_width(&widths(arms, &PANEL_HEADER));
    let compact_w = table_width(&widths(arms, &COMPACT_HEADER)) + 1 + MIN_INFO;
    let panels_ok = w >= panel_w && h >= PANEL_CHROME + PANEL_MIN * k;
    let compact_ok = w >= compact_w && h >= 3 * k;
    let panel_lines: usize = arms
        .iter()
        .map(|a| 4 + panel_notes(a, area.width).len())
        .sum();
    let info_w = u16::try_from(w.saturating_sub(compact_w - MIN_INFO)).unwrap_or(u16::MAX);
    let compact_whole = arms.iter().all(|a| compact_info(a, info_w).len() <= 3);
    if panels_ok && h >= PANEL_CHROME + panel_lines {
        Fit::Panels
    } else if compact_ok && compact_whole {
        Fit::Compact
    } else if panels_ok {
        Fit::Panels
    } else if compact_ok {
        Fit::Compact
    } else {
        Fit::TooSmall(format!(
            "The terminal ({w}x{h}) is too small to show all {k} arms: they need at least \
             {compact_w}x{}. Enlarge it, or watch fewer domains.",
            3 * k
        ))
    }
}

/// Each rate column's width: its widest cell over all arms, or its header's.
fn widths(arms: &[ArmView<'_>], header: &[&str; 6]) -> [u16; 6] {
    let mut w = header.map(width);
    for a in arms {
        for row in rate_cells(a.snap) {
            for (wi, cell) in w.iter_mut().zip(&row) {
                *wi = (*wi).max(width(cell));
            }
        }
    }
    w
}

/// The rate table's width with its column gaps.
fn table_width(w: &[u16; 6]) -> usize {
    w.iter().map(|&x| usize::from(x)).sum::<usize>() + w.len() - 1
}

fn width(s: &str) -> u16 {
    u16::try_from(Line::from(s).width()).unwrap_or(u16::MAX)
}

/// The three rate rows of `s` in columns `w`.
fn rate_table(s: &Snapshot, w: [u16; 6]) -> Table<'static> {
    Table::new(
        rate_cells(s).into_iter().map(Row::new),
        w.map(Constraint::Length),
    )
}

fn draw_panels(f: &mut Frame<'_>, area: Rect, title: &str, arms: &[ArmView<'_>]) {
    let w = widths(arms, &PANEL_HEADER);
    let [top, header, body, help] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(1),
        Constraint::Fill(1),
        Constraint::Length(1),
    ])
    .areas(area);
    let bold = Style::default().add_modifier(Modifier::BOLD);
    f.render_widget(Paragraph::new(title).style(bold), top);
    let columns = Table::new(Vec::<Row>::new(), w.map(Constraint::Length))
        .header(Row::new(PANEL_HEADER).style(bold));
    f.render_widget(columns, header);
    f.render_widget(Paragraph::new("q quits (read-only)"), help);
    let notes: Vec<Vec<String>> = arms.iter().map(|a| panel_notes(a, body.width)).collect();
    let need: Vec<usize> = notes.iter().map(|n| 4 + n.len()).collect();
    let heights = share(&need, usize::from(body.height))
        .into_iter()
        .map(|n| Constraint::Length(u16::try_from(n).unwrap_or(u16::MAX)));
    let panels = Layout::vertical(heights).split(body);
    for ((arm, lines), rect) in arms.iter().zip(notes).zip(panels.iter()) {
        draw_panel(f, *rect, arm, w, lines);
    }
}

/// Panel heights: each as tall as it needs if all fit in `lines`, else [`PANEL_MIN`] each
/// and the lines left handed out one at a time to the panels still short.
fn share(need: &[usize], lines: usize) -> Vec<usize> {
    if need.iter().sum::<usize>() <= lines {
        return need.to_vec();
    }
    let mut got: Vec<usize> = need.iter().map(|&n| n.min(PANEL_MIN)).collect();
    let mut left = lines.saturating_sub(got.iter().sum());
    while left > 0 {
        let before = left;
        for (g, &n) in got.iter_mut().zip(need) {
            if left > 0 && *g < n {
                *g += 1;
                left -= 1;
            }
        }
        if left == before {
            break;
        }
    }
    got
}

/// One arm's panel: a titled block with its rate rows, then its notes, cut to the panel.
fn draw_panel(f: &mut Frame<'_>, area: Rect, a: &ArmView<'_>, w: [u16; 6], notes: Vec<String>) {
    let s = a.snap;
    let tick = s.last_seq.map_or_else(|| "-".to_owned(), |k| k.to_string());
    let named = if a.name == a.domain {
        a.name.to_owned()
    } else {
        format!("{} · domain {}", a.name, a.domain)
    };
    let title = format!("{named} · driver: {} · tick {tick} ", s.driver.as_str());
    let block = Block::default()
        .borders(Borders::TOP)
        .title(title)
        .title_style(Style::default().add_modifier(Modifier::BOLD));
    let inner = block.inner(area);
    f.render_widget(block, area);
    let [rates, rest] = Layout::vertical([Constraint::Length(3), Constraint::Fill(1)]).areas(inner);
    f.render_widget(rate_table(s, w), rates);
    let lines = cut(notes, usize::from(rest.height), usize::from(rest.width));
    f.render_widget(Paragraph::new(lines.join("\n")), rest);
}

/// A panel's last lines: misses, absent samples and the processes' CPU, packed into lines of
/// `width` columns.
fn panel_notes(a: &ArmView<'_>, width: u16) -> Vec<String> {
    let s = a.snap;
    let [m_s, m_e, m_c] = s.missing;
    let mut items = vec![
        format!("deadline misses {}", s.deadline_misses),
        format!("absent samples {m_s}/{m_e}/{m_c}"),
    ];
    items.extend(cpu_items(a.procs, "CPU [%] ", 1, str::to_owned));
    pack(&items, usize::from(width), " · ")
}

/// `name cpu` of each process (`label` before the first), or that there are none.
fn cpu_items(
    procs: &[ProcCpu],
    label: &str,
    prec: usize,
    name: impl Fn(&str) -> String,
) -> Vec<String> {
    if procs.is_empty() {
        return vec![format!("{label}no processes")];
    }
    procs
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let label = if i == 0 { label } else { "" };
            format!("{label}{} {}", name(&p.name), num(p.cpu_pct, prec))
        })
        .collect()
}

/// `items` joined by `sep` into lines of at most `width` columns; an item wider than a line
/// gets a line of its own (cut when drawn).
fn pack(items: &[String], width: usize, sep: &str) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for item in items {
        match lines.last_mut() {
            Some(l) if chars(l) + chars(sep) + chars(item) <= width => {
                l.push_str(sep);
                l.push_str(item);
            }
            _ => lines.push(item.clone()),
        }
    }
    lines
}

fn chars(s: &str) -> usize {
    Line::from(s).width()
}

/// The first `max` of `lines`, the last of them ending in `…` if any were left out (so a cut
/// is seen, not silent).
fn cut(mut lines: Vec<String>, max: usize, width: usize) -> Vec<String> {
    if lines.len() > max && max > 0 {
        lines.truncate(max);
        if let Some(last) = lines.last_mut() {
            let keep = width.saturating_sub(2).min(chars(last));
            *last = last.chars().take(keep).collect::<String>() + " …";
        }
    }
    lines
}

fn draw_compact(f: &mut Frame<'_>, area: Rect, title: &str, arms: &[ArmView<'_>]) {
    let w = widths(arms, &COMPACT_HEADER);
    let spare = usize::from(area.height) - 3 * arms.len();
    let mut rows = vec![Constraint::Length(u16::from(spare >= 1))];
    rows.push(Constraint::Length(u16::from(spare >= 2)));
    rows.extend(arms.iter().map(|_| Constraint::Length(3)));
    let areas = Layout::vertical(rows).split(area);
    let bold = Style::default().add_modifier(Modifier::BOLD);
    f.render_widget(
        Paragraph::new(format!("{title} · q quits")).style(bold),
        areas[0],
    );
    let mut header = COMPACT_HEADER.to_vec();
    header.push("arm");
    let mut cols = w.map(Constraint::Length).to_vec();
    cols.push(Constraint::Fill(1));
    f.render_widget(
        Table::new(Vec::<Row>::new(), cols).header(Row::new(header).style(bold)),
        areas[1],
    );
    let left = u16::try_from(table_width(&w)).unwrap_or(u16::MAX);
    for (a, rect) in arms.iter().zip(&areas[2..]) {
        let [rates, info] = Layout::horizontal([Constraint::Length(left), Constraint::Fill(1)])
            .spacing(1)
            .areas(*rect);
        f.render_widget(rate_table(a.snap, w), rates);
        let lines = cut(compact_info(a, info.width), 3, usize::from(info.width));
        f.render_widget(Paragraph::new(lines.join("\n")), info);
    }
}

/// The compact layout's text of an arm: its name first, so that it is always seen.
fn compact_info(a: &ArmView<'_>, width: u16) -> Vec<String> {
    let s = a.snap;
    let mut items = vec![
        a.name.to_owned(),
        s.driver.as_str().to_owned(),
        format!("misses {}", s.deadline_misses),
    ];
    // Node names without the `arm-` all of them have: the column is narrow.
    let short = |n: &str| n.strip_prefix("arm-").unwrap_or(n).to_owned();
    items.extend(cpu_items(a.procs, "CPU% ", 0, short));
    pack(&items, usize::from(width), " · ")
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::model::{DriverState, Labels, Window};
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    fn snap(seq: u64) -> Snapshot {
        let w = Window {
            samples: 1000,
            seqs: Some((seq - 999, seq)),
            absent: 0,
        };
        Snapshot {
            rates_hz: [1000.0, 999.0, 998.0],
            window_s: 1.0,
            windows: [w; 3],
            spans: [None; 5],
            deadline_misses: 2,
            missing: [0, 1, 0],
            driver: DriverState::Running,
            last_seq: Some(seq),
            labels: Labels::default(),
            motion: None,
        }
    }

    fn procs() -> Vec<ProcCpu> {
        [
            "arm-driver-sim",
            "arm-estimator",
            "arm-controller",
            "arm-record",
        ]
        .iter()
        .zip(1..)
        .map(|(n, pid)| ProcCpu {
            name: (*n).into(),
            pid,
            cpu_pct: Some(f64::from(pid) * 2.5),
        })
        .collect()
    }

    /// The screen of `k` arms on a `w`x`h` terminal, as text.
    fn screen(k: usize, w: u16, h: u16) -> String {
        let names: Vec<String> = (0..k).map(|i| format!("arm-{i}")).collect();
        let snaps: Vec<Snapshot> = (0..k as u64).map(|i| snap(5000 + 1000 * i)).collect();
        let procs = procs();
        let arms: Vec<ArmView<'_>> = (0..k)
            .map(|i| ArmView {
                name: &names[i],
                domain: &names[i],
                snap: &snaps[i],
                procs: &procs,
            })
            .collect();
        let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
        t.draw(|f| draw_arms(f, 3.0, &arms)).unwrap();
        let buf = t.backend().buffer();
        (0..buf.area.height)
            .map(|y| {
                (0..buf.area.width)
                    .map(|x| buf[(x, y)].symbol())
                    .collect::<String>()
                    + "\n"
            })
            .collect()
    }

    /// The lines of arm `i` of `k`: from the line naming it to the next arm's.
    fn section(screen: &str, i: usize, k: usize) -> Vec<&str> {
        let lines: Vec<&str> = screen.lines().collect();
        let at = |j: usize| lines.iter().position(|l| l.contains(&format!("arm-{j} ")));
        let start = at(i).unwrap_or_else(|| panic!("arm-{i} missing in\n{screen}"));
        let end = if i + 1 < k {
            at(i + 1).unwrap()
        } else {
            lines.len()
        };
        lines[start..end].to_vec()
    }

    /// The sensor row's fields of a section: rate, samples, absent, window, seqs.
    fn sensor_row(lines: &[&str]) -> Vec<String> {
        let row = lines
            .iter()
            .find(|l| l.trim_start().starts_with("arm/sensor"))
            .unwrap();
        row.split_whitespace()
            .skip(1)
            .take(5)
            .map(str::to_owned)
            .collect()
    }

    #[test]
    fn every_arm_gets_a_panel_with_its_rates_state_misses_and_cpu() {
        let text = screen(2, 80, 24);
        for i in 0..2 {
            let s = section(&text, i, 2);
            let seq = 5000 + 1000 * i;
            let want = [
                "1000",
                "1000",
                "0",
                "1000.0",
                &format!("{}..={seq}", seq - 999),
            ];
            assert_eq!(sensor_row(&s), want, "\n{text}");
            let all = s.join("\n");
            for want in [
                "driver: running",
                "deadline misses 2",
                "arm-estimator 5.0",
                "arm-record 10.0",
            ] {
                assert!(all.contains(want), "arm {i}: {want:?} missing in\n{text}");
            }
        }
        assert!(
            text.contains("rate [Hz]") && text.contains("q quits"),
            "{text}"
        );
    }

    #[test]
    fn eight_arms_fit_an_80x24_terminal_in_the_compact_layout() {
        let text = screen(8, 80, 24);
        for i in 0..8 {
            let s = section(&text, i, 8);
            assert_eq!(s.len(), 3, "arm {i}\n{text}");
            let seq = 5000 + 1000 * i;
            assert_eq!(
                sensor_row(&s)[4],
                format!("{}..={seq}", seq - 999),
                "\n{text}"
            );
            let all = s.join("\n");
            for want in [
                "arm/estimate",
                "arm/command",
                "running",
                "misses 2",
                "estimator 5",
            ] {
                assert!(all.contains(want), "arm {i}: {want:?} missing in\n{text}");
            }
        }
        // Lines to spare: a title and the columns' names.
        let roomy = screen(8, 80, 26);
        assert!(roomy.starts_with("arm-top · 8 arms"), "{roomy}");
        assert!(roomy.lines().nth(1).unwrap().contains("seq"), "{roomy}");
    }

    #[test]
    fn a_terminal_too_small_for_every_arm_says_so() {
        let text = screen(8, 80, 20);
        assert!(text.contains("too small to show all 8 arms"), "{text}");
        assert!(text.contains("(80x20)") && text.contains("x24"), "{text}");
        assert!(!text.contains("arm/sensor"), "{text}");
    }

    #[test]
    fn lines_are_packed_to_the_width_and_a_cut_is_marked() {
        let items = ["aaaa", "bb", "cccccc", "d"].map(str::to_owned);
        assert_eq!(pack(&items, 9, " · "), ["aaaa · bb", "cccccc", "d"]);
        let lines = cut(pack(&items, 9, " · "), 2, 9);
        assert_eq!(lines, ["aaaa · bb", "cccccc …"]);
    }

    #[test]
    fn panels_short_of_lines_get_their_minimum_then_the_rest_in_turn() {
        assert_eq!(share(&[6, 6], 20), [6, 6]);
        assert_eq!(share(&[7, 6, 7], 17), [6, 6, 5]);
        assert_eq!(share(&[8, 8], 10), [5, 5]);
    }
}
