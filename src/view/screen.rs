//! What the viewer shows, and how it is drawn: a pure function from a [`Screen`] (and the
//! time "now", for ages) to a ratatui [`Buffer`]. No terminal, no IPC: the unit tests
//! draw into a buffer and read it back.

use affectrl_shared::config::{Config, ConfigError, Setting};
use affectrl_shared::messages::{AffectMsg, Expression, SourceKind, ViewMsg};
use affectrl_shared::{Action, Cell, CellPos, Map};
use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph, Widget, Wrap};
use std::time::{Duration, Instant};

/// What the viewer knows of the session's experiment (from its `config.toml`).
#[derive(Debug, Clone)]
pub struct WorldInfo {
    pub map: Map,
    pub cell_size: f32,
    pub setting: Setting,
    /// The critical period of the setting (first and last trial), if it has one.
    pub period: Option<(u32, u32)>,
    pub trials: u32,
    pub runs: u32,
    pub max_steps: u32,
}

impl WorldInfo {
    pub fn from_config(config: &Config) -> Result<WorldInfo, ConfigError> {
        let map = config.map()?;
        let setting = config.experiment.setting;
        Ok(WorldInfo {
            map,
            cell_size: config.world.cell_size,
            setting,
            period: config.period(setting).map(|p| (p.first, p.last)),
            trials: config.experiment.trials,
            runs: config.experiment.runs,
            max_steps: config.world.max_steps,
        })
    }
}

/// Where the viewer is in the life of the session.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    /// The session is not running (yet): why.
    Waiting(String),
    /// The session runs; the viewer waits for its processes to connect: who.
    Connecting(String),
    /// Subscribed to the views and the affect of the agent.
    Live,
    /// The session (or this agent's part of it) is over: why. The viewer holds no port.
    Ended(String),
    /// The viewer could not go on: the error. The viewer holds no port.
    Failed(String),
}

/// The last finished trial of the agent (from the session's trial records).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialDone {
    pub run: u32,
    pub trial: u32,
    pub steps: u32,
    pub censored: bool,
}

/// Everything one frame shows.
#[derive(Debug, Clone)]
pub struct Screen {
    pub session: String,
    pub agent: u32,
    pub world: Option<WorldInfo>,
    pub status: Status,
    /// The newest valid view of the agent's steps (`View::seq` counts the world's
    /// steps), and when it arrived.
    pub view: Option<(ViewMsg, Instant)>,
    /// The newest judgement for the agent, and when it arrived.
    pub affect: Option<(AffectMsg, Instant)>,
    /// The newest answer was an abstention (no judgement for that view).
    pub abstained: bool,
    /// Views received by this viewer.
    pub views: u64,
    /// Steps per second of the world (from the views' sequence numbers), once
    /// measured over a second.
    pub step_rate: Option<f64>,
    pub judgements: u64,
    pub abstentions: u64,
    pub last_trial: Option<TrialDone>,
    /// Malformed messages ignored.
    pub rejected: u64,
    /// Why the viewer gets no affect (no free subscriber slot), if it gets none.
    pub affect_unavailable: Option<String>,
}

impl Screen {
    pub fn new(session: &str, agent: u32) -> Screen {
        Screen {
            session: session.to_string(),
            agent,
            world: None,
            status: Status::Waiting(format!("waiting for session {session}")),
            view: None,
            affect: None,
            abstained: false,
            views: 0,
            step_rate: None,
            judgements: 0,
            abstentions: 0,
            last_trial: None,
            rejected: 0,
            affect_unavailable: None,
        }
    }

    /// The session or the viewer is over (nothing more will arrive).
    pub fn is_over(&self) -> bool {
        matches!(self.status, Status::Ended(_) | Status::Failed(_))
    }
}

/// An arrow for a heading (0 east, 4 north, 8 west, 12 south; 16 headings on 8 arrows).
pub fn arrow(heading: u8) -> char {
    const ARROWS: [char; 8] = ['→', '↗', '↑', '↖', '←', '↙', '↓', '↘'];
    ARROWS[usize::from(heading.div_ceil(2) % 8)]
}

/// The compass name of a heading.
pub fn compass(heading: u8) -> &'static str {
    const NAMES: [&str; 16] = [
        "E", "ENE", "NE", "NNE", "N", "NNW", "NW", "WNW", "W", "WSW", "SW", "SSW", "S", "SSE",
        "SE", "ESE",
    ];
    NAMES[usize::from(heading % 16)]
}

fn action_name(a: u8) -> &'static str {
    match Action::from_index(usize::from(a)) {
        Some(Action::Forward) => "forward",
        Some(Action::Left) => "turn left",
        Some(Action::Right) => "turn right",
        Some(Action::LeftForward) => "left + forward",
        Some(Action::RightForward) => "right + forward",
        None => "?",
    }
}

fn expression_color(e: Expression) -> Color {
    match e {
        Expression::Happy => Color::Green,
        Expression::Fear => Color::Red,
        Expression::Neutral => Color::Gray,
        Expression::Angry => Color::LightRed,
        Expression::Disgust => Color::Magenta,
        Expression::Sad => Color::Blue,
        Expression::Surprise => Color::Yellow,
    }
}

/// A horizontal bar of `width` cells for `value` in [0, 1], in eighths of a cell; the
/// empty part is a light shade so the track stays visible.
pub fn bar(value: f32, width: usize) -> String {
    const PARTS: [char; 8] = [' ', '▏', '▎', '▍', '▌', '▋', '▊', '▉'];
    let v = if value.is_finite() {
        value.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let eighths = (v * (width * 8) as f32).round() as usize;
    let (full, part) = (eighths / 8, eighths % 8);
    let mut s = String::with_capacity(width * 3);
    s.extend(std::iter::repeat_n('█', full));
    if full < width {
        if part > 0 {
            s.push(PARTS[part]);
        } else {
            s.push('░');
        }
        s.extend(std::iter::repeat_n('░', width - full - 1));
    }
    s
}

/// "950", "63.4k".
fn rate(per_s: f64) -> String {
    if per_s >= 1000.0 {
        format!("{:.1}k", per_s / 1000.0)
    } else {
        format!("{per_s:.0}")
    }
}

fn ago(at: Instant, now: Instant) -> String {
    let d = now.saturating_duration_since(at);
    if d < Duration::from_secs(10) {
        format!("{:.1} s ago", d.as_secs_f64())
    } else {
        format!("{:.0} s ago", d.as_secs_f64())
    }
}

/// Width of the information panel (the map gets the rest).
const INFO_WIDTH: u16 = 40;

/// Cell sizes in characters (width, height) the map is drawn with, largest first: a
/// terminal character is about twice as tall as wide, so cells are twice as wide.
const SCALES: [(u16, u16); 4] = [(6, 3), (4, 2), (2, 1), (1, 1)];

/// The largest scale at which a `w`×`h` map fits into `area` (at least 1×1).
fn scale_for(w: u16, h: u16, avail_w: u16, avail_h: u16) -> (u16, u16) {
    SCALES
        .into_iter()
        .find(|&(cw, ch)| w.saturating_mul(cw) <= avail_w && h.saturating_mul(ch) <= avail_h)
        .unwrap_or((1, 1))
}

/// Draw `screen` into `buf` over `area` as it is at `now`.
pub fn render(screen: &Screen, now: Instant, area: Rect, buf: &mut Buffer) {
    if area.width < 20 || area.height < 6 {
        buf.set_stringn(
            area.x,
            area.y,
            "terminal too small",
            usize::from(area.width),
            Style::default(),
        );
        return;
    }
    let [title, body, help] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Min(4),
        Constraint::Length(1),
    ])
    .areas(area);
    render_title(screen, title, buf);
    render_help(screen, help, buf);

    // The map panel: as large a scale as fits next to the information panel.
    let (mw, mh) = screen
        .world
        .as_ref()
        .map_or((9, 7), |w| (w.map.width() as u16, w.map.height() as u16));
    let side_by_side = body.width >= INFO_WIDTH + mw + 2;
    let (map_area, info_area) = if side_by_side {
        let (cw, _) = scale_for(
            mw,
            mh,
            body.width - INFO_WIDTH - 2,
            body.height.saturating_sub(2),
        );
        let [m, i] =
            Layout::horizontal([Constraint::Length(mw * cw + 2), Constraint::Min(INFO_WIDTH)])
                .areas(body);
        (m, i)
    } else {
        // Narrow: the map above, the information below.
        let (_, ch) = scale_for(mw, mh, body.width.saturating_sub(2), body.height / 2);
        let [m, i] =
            Layout::vertical([Constraint::Length(mh * ch + 2), Constraint::Min(3)]).areas(body);
        (m, i)
    };
    render_map(screen, map_area, buf);
    render_info(screen, now, info_area, buf);
}

fn render_title(screen: &Screen, area: Rect, buf: &mut Buffer) {
    let (status, style) = match &screen.status {
        Status::Waiting(_) => ("waiting".to_string(), Style::new().fg(Color::Yellow)),
        Status::Connecting(_) => ("connecting".to_string(), Style::new().fg(Color::Yellow)),
        Status::Live => (
            "● live".to_string(),
            Style::new().fg(Color::Green).add_modifier(Modifier::BOLD),
        ),
        Status::Ended(_) => (
            "session ended".to_string(),
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        ),
        Status::Failed(_) => (
            "error".to_string(),
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        ),
    };
    let left = Line::from(vec![
        Span::styled(" affectrl view", Style::new().add_modifier(Modifier::BOLD)),
        Span::raw(format!(
            "  session {}  agent {}",
            screen.session, screen.agent
        )),
    ]);
    buf.set_line(area.x, area.y, &left, area.width);
    let w = status.chars().count() as u16 + 1;
    if area.width > w {
        buf.set_stringn(
            area.x + area.width - w,
            area.y,
            &status,
            usize::from(w),
            style,
        );
    }
}

fn render_help(screen: &Screen, area: Rect, buf: &mut Buffer) {
    let text = if screen.is_over() {
        " q quit"
    } else {
        " q quit · the newest step is shown; the expression is the newest judgement"
    };
    buf.set_stringn(
        area.x,
        area.y,
        text,
        usize::from(area.width),
        Style::new().fg(Color::DarkGray),
    );
}

/// The maze, one cell `cw`×`ch` characters, and the agent as an arrow at its position
/// within its cell.
fn render_map(screen: &Screen, area: Rect, buf: &mut Buffer) {
    let block = Block::bordered().title(" maze ");
    let inner = block.inner(area);
    block.render(area, buf);
    let Some(world) = &screen.world else {
        buf.set_stringn(
            inner.x,
            inner.y,
            "(no map yet)",
            usize::from(inner.width),
            Style::default(),
        );
        return;
    };
    let map = &world.map;
    let (w, h) = (map.width() as u16, map.height() as u16);
    let (cw, ch) = scale_for(w, h, inner.width, inner.height);
    let social_on = screen
        .view
        .as_ref()
        .is_some_and(|(v, _)| v.view.social_on == 1);
    for (pos, cell) in map.cells() {
        let (col, row) = (pos.col as u16, pos.row as u16);
        let (style, fill, label) = match cell {
            Cell::Wall => (Style::new().fg(Color::DarkGray), '█', None),
            Cell::Path => (Style::default(), ' ', None),
            Cell::Start => (Style::default(), ' ', Some('S')),
            Cell::Key(k) => (Style::default(), ' ', Some(char::from(b'0' + k))),
            Cell::Food => (
                Style::new().bg(Color::Green).fg(Color::Black),
                ' ',
                Some('F'),
            ),
            Cell::Social if social_on => (
                Style::new()
                    .bg(Color::Yellow)
                    .fg(Color::Black)
                    .add_modifier(Modifier::BOLD),
                ' ',
                Some('E'),
            ),
            Cell::Social => (
                Style::new().bg(Color::Rgb(90, 80, 40)).fg(Color::White),
                ' ',
                Some('E'),
            ),
        };
        for dy in 0..ch {
            for dx in 0..cw {
                let (x, y) = (col * cw + dx, row * ch + dy);
                if x >= inner.width || y >= inner.height {
                    continue;
                }
                let c = if dx == (cw - 1) / 2 && dy == (ch - 1) / 2 {
                    label.unwrap_or(fill)
                } else {
                    fill
                };
                buf[(inner.x + x, inner.y + y)].set_char(c).set_style(style);
            }
        }
    }
    let Some((v, _)) = &screen.view else {
        return;
    };
    let p = v.view.after;
    if !(p.x.is_finite() && p.y.is_finite()) || p.x < 0.0 || p.y < 0.0 {
        return;
    }
    let x = (p.x / world.cell_size * f32::from(cw)).floor();
    let y = (p.y / world.cell_size * f32::from(ch)).floor();
    if x < f32::from(w * cw).min(f32::from(inner.width))
        && y < f32::from(h * ch).min(f32::from(inner.height))
    {
        let cell = &mut buf[(inner.x + x as u16, inner.y + y as u16)];
        let bg = cell.bg;
        cell.set_char(arrow(p.heading)).set_style(
            Style::new()
                .fg(Color::LightRed)
                .bg(bg)
                .add_modifier(Modifier::BOLD),
        );
    }
}

fn render_info(screen: &Screen, now: Instant, area: Rect, buf: &mut Buffer) {
    let [exp_area, affect_area] =
        Layout::vertical([Constraint::Length(9), Constraint::Min(3)]).areas(area);
    Paragraph::new(experiment_lines(screen, now))
        .wrap(Wrap { trim: true })
        .block(Block::bordered().title(" experiment "))
        .render(exp_area, buf);
    let inner_width = affect_area.width.saturating_sub(2);
    Paragraph::new(affect_lines(screen, now, inner_width))
        .wrap(Wrap { trim: false })
        .block(Block::bordered().title(" affect "))
        .render(affect_area, buf);
}

fn dim() -> Style {
    Style::new().fg(Color::DarkGray)
}

fn experiment_lines(screen: &Screen, now: Instant) -> Vec<Line<'static>> {
    let mut lines = Vec::with_capacity(7);
    match &screen.status {
        Status::Waiting(why) | Status::Connecting(why) => {
            lines.push(Line::styled(why.clone(), Style::new().fg(Color::Yellow)));
        }
        Status::Ended(why) => lines.push(Line::styled(
            format!("session ended: {why}"),
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        )),
        Status::Failed(why) => lines.push(Line::styled(
            format!("error: {why}"),
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        )),
        Status::Live => {}
    }
    let world = screen.world.as_ref();
    let trials = world.map_or(String::new(), |w| format!(" / {}", w.trials));
    match &screen.view {
        Some((m, at)) => {
            let v = &m.view;
            lines.push(Line::from(vec![
                Span::raw(format!("run {}  ", m.run)),
                Span::styled(
                    format!("trial {}{trials}  step {}", v.trial, v.step),
                    Style::new().add_modifier(Modifier::BOLD),
                ),
            ]));
            let (text, style) = if v.social_on == 1 {
                (
                    "ON",
                    Style::new()
                        .fg(Color::Black)
                        .bg(Color::Yellow)
                        .add_modifier(Modifier::BOLD),
                )
            } else {
                ("off", Style::new().fg(Color::Gray))
            };
            let mut social = vec![
                Span::raw("social period "),
                Span::styled(format!(" {text} "), style),
            ];
            if let Some(w) = world {
                social.push(Span::styled(
                    format!("  {}: {}", w.setting, period_desc(w)),
                    dim(),
                ));
            }
            lines.push(Line::from(social));
            let p = v.after;
            let cell = world.map_or(String::new(), |w| {
                let c = CellPos::containing(p.x, p.y, w.cell_size);
                let kind = match w.map.cell(c) {
                    Cell::Social => " E",
                    Cell::Food => " F",
                    Cell::Start => " S",
                    _ => "",
                };
                format!("  cell {},{}{kind}", c.col, c.row)
            });
            lines.push(Line::raw(format!(
                "agent {} {} ({})  x {:.0} y {:.0}{cell}",
                arrow(p.heading),
                compass(p.heading),
                p.heading,
                p.x,
                p.y,
            )));
            let food = if v.food == 1 { " · food!" } else { "" };
            let crossing = if m.crossing == 1 { " · crosses E" } else { "" };
            lines.push(Line::raw(format!(
                "action {}{crossing}{food}",
                action_name(v.action)
            )));
            let per_s = screen
                .step_rate
                .map_or(String::new(), |r| format!(" · {}/s", rate(r)));
            lines.push(Line::styled(
                format!("{} steps{per_s} · {}", v.seq, ago(*at, now)),
                dim(),
            ));
        }
        None => {
            if screen.status == Status::Live {
                lines.push(Line::raw("waiting for the first view"));
            }
            if let Some(w) = world {
                lines.push(Line::styled(
                    format!("setting {} · social period {}", w.setting, period_desc(w)),
                    dim(),
                ));
                lines.push(Line::styled(
                    format!("runs {} · trials {}", w.runs, w.trials),
                    dim(),
                ));
            }
        }
    }
    if let Some(t) = screen.last_trial {
        let censored = if t.censored { " (step cap)" } else { "" };
        lines.push(Line::styled(
            format!(
                "last trial: {} of run {} in {} steps{censored}",
                t.trial, t.run, t.steps
            ),
            dim(),
        ));
    }
    lines
}

/// "trials 20-30" or "none": the critical period of the session's setting.
fn period_desc(w: &WorldInfo) -> String {
    match w.period {
        Some((first, last)) => format!("trials {first}-{last}"),
        None => "none".to_string(),
    }
}

fn affect_lines(screen: &Screen, now: Instant, width: u16) -> Vec<Line<'static>> {
    let mut lines = Vec::with_capacity(11);
    let Some((m, at)) = &screen.affect else {
        if let Some(why) = &screen.affect_unavailable {
            lines.push(Line::styled(
                format!("no expression: {why}"),
                Style::new().fg(Color::Yellow),
            ));
            return lines;
        }
        lines.push(Line::styled("no expression yet", dim()));
        if screen.abstentions > 0 {
            lines.push(Line::styled(
                format!("{} views not judged", screen.abstentions),
                dim(),
            ));
        }
        return lines;
    };
    let a = &m.affect;
    let dominant = a.dominant();
    let source = SourceKind::from_u8(a.source).map_or("?", SourceKind::name);
    let mut head = vec![
        Span::raw("expression "),
        Span::styled(
            format!(" {} ", dominant.name().to_uppercase()),
            Style::new()
                .fg(Color::Black)
                .bg(expression_color(dominant))
                .add_modifier(Modifier::BOLD),
        ),
        Span::styled(format!("  {source}"), dim()),
    ];
    if a.face == 0 {
        head.push(Span::styled("  no face", Style::new().fg(Color::Yellow)));
    }
    lines.push(Line::from(head));
    // "▶ surprise " (11) + bar + " 1.00" (5)
    let bar_width = usize::from(width.saturating_sub(17)).clamp(4, 24);
    for e in Expression::ALL {
        let v = a.intensities[e as usize];
        let is_dominant = e == dominant && a.face == 1;
        let mark = if is_dominant { "▶" } else { " " };
        let name_style = if is_dominant {
            Style::new().add_modifier(Modifier::BOLD)
        } else {
            Style::default()
        };
        lines.push(Line::from(vec![
            Span::styled(format!("{mark} {:<9}", e.name()), name_style),
            Span::styled(bar(v, bar_width), Style::new().fg(expression_color(e))),
            Span::raw(format!(" {v:.2}")),
        ]));
    }
    lines.push(Line::styled(
        format!(
            "judged trial {} step {} · {}",
            m.trial,
            m.step,
            ago(*at, now)
        ),
        dim(),
    ));
    let last = if screen.abstained {
        " · last view not judged"
    } else {
        ""
    };
    lines.push(Line::styled(
        format!(
            "{} judged, {} not{last}",
            screen.judgements, screen.abstentions
        ),
        dim(),
    ));
    lines
}

/// The symbols of `buf` as text, one line a row, trailing spaces removed.
pub fn buffer_text(buf: &Buffer) -> String {
    let area = buf.area;
    let mut out = String::with_capacity(usize::from(area.width + 1) * usize::from(area.height));
    for y in area.y..area.y + area.height {
        let mut line = String::with_capacity(usize::from(area.width));
        for x in area.x..area.x + area.width {
            line.push_str(buf[(x, y)].symbol());
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

/// `screen` drawn as text of `width`×`height` characters.
pub fn text(screen: &Screen, now: Instant, width: u16, height: u16) -> String {
    let area = Rect::new(0, 0, width, height);
    let mut buf = Buffer::empty(area);
    render(screen, now, area, &mut buf);
    buffer_text(&buf)
}

#[cfg(test)]
mod tests {
    use super::*;
    use affectrl_shared::messages::{Affect, AffectKind, PoseMsg, View};
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    fn world() -> WorldInfo {
        let mut c = Config::default();
        c.experiment.setting = Setting::A;
        WorldInfo::from_config(&c).unwrap()
    }

    fn view(x: f32, y: f32, heading: u8, social_on: u8) -> ViewMsg {
        ViewMsg {
            view: View {
                seq: 41,
                agent: 0,
                trial: 12,
                step: 345,
                action: 0,
                food: 0,
                social_on,
                _pad: 0,
                before: PoseMsg::default(),
                after: PoseMsg {
                    x,
                    y,
                    heading,
                    _pad: [0; 3],
                },
            },
            run: 3,
            crossing: 1,
            lineage: 0,
            _pad: [0; 2],
        }
    }

    fn judgement(intensities: [f32; 7], face: u8) -> AffectMsg {
        AffectMsg {
            affect: Affect {
                seq: 7,
                agent: 0,
                trial: 12,
                step: 345,
                timestamp_ns: 0,
                intensities,
                face,
                source: SourceKind::Camera as u8,
                _pad: [0; 2],
            },
            view_seq: 41,
            t_publish_ns: 0,
            agent: 0,
            run: 3,
            trial: 12,
            step: 345,
            kind: AffectKind::Judgement as u8,
            _pad: [0; 7],
        }
    }

    fn live(now: Instant) -> Screen {
        let mut s = Screen::new("abc123", 0);
        s.world = Some(world());
        s.status = Status::Live;
        // The default (compact) map: E is at column 3, row 3 (x 60..80, y 60..80).
        s.view = Some((view(70.0, 70.0, 8, 1), now));
        let mut i = [0.0; 7];
        i[Expression::Happy as usize] = 0.8;
        i[Expression::Fear as usize] = 0.1;
        i[Expression::Neutral as usize] = 0.1;
        s.affect = Some((judgement(i, 1), now));
        s.judgements = 5;
        s.abstentions = 1;
        s
    }

    /// The character at (x, y) of a text screen.
    fn at(text: &str, x: usize, y: usize) -> char {
        text.lines().nth(y).unwrap().chars().nth(x).unwrap_or(' ')
    }

    #[test]
    fn arrows_and_compass_follow_the_heading() {
        assert_eq!(arrow(0), '→');
        assert_eq!(arrow(4), '↑');
        assert_eq!(arrow(8), '←');
        assert_eq!(arrow(12), '↓');
        assert_eq!(arrow(15), '→');
        assert_eq!(compass(4), "N");
        assert_eq!(compass(10), "SW");
    }

    #[test]
    fn bars_fill_in_eighths_and_clamp() {
        assert_eq!(bar(0.0, 4), "░░░░");
        assert_eq!(bar(1.0, 4), "████");
        assert_eq!(bar(0.5, 4), "██░░");
        assert_eq!(bar(0.5625, 4), "██▎░");
        assert_eq!(bar(2.0, 3), "███");
        assert_eq!(bar(f32::NAN, 3), "░░░");
        for v in [0.0, 0.13, 0.5, 0.99, 1.0] {
            assert_eq!(bar(v, 20).chars().count(), 20);
        }
    }

    #[test]
    fn maze_with_the_agent_arrow_at_its_position() {
        let now = Instant::now();
        let s = live(now);
        let t = text(&s, now, 80, 24);
        // 80 columns: 36 for the map, so cells are 4×2; the maze block starts at row 1,
        // its inside at (1, 2). Row 0 of the map is all wall.
        assert!(t.lines().nth(1).unwrap().contains("maze"), "{t}");
        assert_eq!(at(&t, 1, 2), '█', "{t}");
        // The agent at (70, 70) with cells of 20: cell (3, 3), character (3·4 + 2, 3·2 + 1)
        // = (14, 7) inside the block, heading 8 (west): ←.
        assert_eq!(at(&t, 1 + 14, 2 + 7), '←', "{t}");
        // The food cell (2, 5) is labelled F at its middle character.
        assert_eq!(at(&t, 1 + 2 * 4 + 1, 2 + 5 * 2), 'F', "{t}");
        // The start (7, 3) is labelled S.
        assert_eq!(at(&t, 1 + 7 * 4 + 1, 2 + 3 * 2), 'S', "{t}");
        // The arrow keeps the cell's colour (E, lit: the period is on) and is bold red.
        let area = Rect::new(0, 0, 80, 24);
        let mut buf = Buffer::empty(area);
        render(&s, now, area, &mut buf);
        let c = &buf[(15, 9)];
        assert_eq!(c.symbol(), "←");
        assert_eq!(c.fg, Color::LightRed);
        assert_eq!(c.bg, Color::Yellow);
        assert!(c.modifier.contains(Modifier::BOLD));
    }

    #[test]
    fn trial_step_and_social_period() {
        let now = Instant::now();
        let mut s = live(now);
        let t = text(&s, now, 80, 24);
        assert!(t.contains("● live"), "{t}");
        assert!(t.contains("session abc123  agent 0"), "{t}");
        assert!(t.contains("run 3  trial 12 / 200  step 345"), "{t}");
        assert!(t.contains("social period  ON"), "{t}");
        assert!(t.contains("agent ← W (8)  x 70 y 70  cell 3,3 E"), "{t}");
        assert!(t.contains("41 steps · 0.0 s ago"), "{t}");
        s.step_rate = Some(63_400.0);
        let t = text(&s, now, 80, 24);
        assert!(t.contains("41 steps · 63.4k/s · 0.0 s ago"), "{t}");
        // Off: the E cell is drawn unlit.
        s.view = Some((view(70.0, 70.0, 4, 0), now));
        let t = text(&s, now, 80, 24);
        assert!(t.contains("social period  off"), "{t}");
        assert_eq!(at(&t, 1 + 14, 2 + 7), '↑', "{t}");
        let area = Rect::new(0, 0, 80, 24);
        let mut buf = Buffer::empty(area);
        render(&s, now, area, &mut buf);
        assert_ne!(buf[(14, 8)].bg, Color::Yellow);
    }

    #[test]
    fn expression_bars_and_the_dominant_expression() {
        let now = Instant::now();
        let s = live(now);
        let t = text(&s, now, 80, 24);
        assert!(t.contains("expression  HAPPY   camera"), "{t}");
        let line = |name: &str| {
            t.lines()
                .find(|l| l.contains(&format!(" {name} ")))
                .unwrap_or_else(|| panic!("no bar of {name} in\n{t}"))
                .trim_end_matches(['│', ' '])
                .to_string()
        };
        let happy = line("happy");
        assert!(happy.contains("▶ happy"), "{happy}");
        assert!(happy.ends_with("0.80"), "{happy}");
        let fear = line("fear");
        assert!(!fear.contains('▶'), "{fear}");
        assert!(fear.ends_with("0.10"), "{fear}");
        // Full cells of the bar (the map's walls are on the same line).
        let full = |l: &str| {
            let bar = l.rsplit("││").next().unwrap();
            bar.chars().filter(|&c| c == '█').count()
        };
        assert!(full(&happy) > 4 * full(&fear), "{happy}\n{fear}");
        assert!(line("angry").ends_with("0.00"));
        for e in Expression::ALL {
            line(e.name());
        }
        assert!(t.contains("judged trial 12 step 345"), "{t}");
        assert!(t.contains("5 judged, 1 not"), "{t}");
    }

    #[test]
    fn no_face_reads_neutral_and_ties_mark_nothing_but_neutral() {
        let now = Instant::now();
        let mut s = live(now);
        s.affect = Some((judgement(Expression::Happy.one_hot(), 0), now));
        let t = text(&s, now, 80, 24);
        assert!(t.contains("NEUTRAL"), "{t}");
        assert!(t.contains("no face"), "{t}");
        assert!(!t.contains('▶'), "{t}");
    }

    #[test]
    fn waiting_ended_and_empty_screens() {
        let now = Instant::now();
        let mut s = Screen::new("xyz", 2);
        s.status = Status::Waiting("session xyz is not running".into());
        let t = text(&s, now, 80, 24);
        assert!(t.contains("waiting"), "{t}");
        assert!(t.contains("session xyz is not running"), "{t}");
        assert!(t.contains("no expression yet"), "{t}");
        assert!(t.contains("(no map yet)"), "{t}");
        s.world = Some(world());
        s.status = Status::Live;
        let t = text(&s, now, 80, 24);
        assert!(t.contains("waiting for the first view"), "{t}");
        assert!(t.contains("setting a · social period trials 20-30"), "{t}");
        let mut s = live(now);
        s.status = Status::Ended("stopped by the launcher".into());
        s.last_trial = Some(TrialDone {
            run: 3,
            trial: 11,
            steps: 87,
            censored: false,
        });
        let t = text(&s, now, 80, 24);
        assert!(t.lines().next().unwrap().ends_with("session ended"), "{t}");
        assert!(t.contains("session ended: stopped by the launcher"), "{t}");
        assert!(t.contains("last trial: 11 of run 3 in 87 steps"), "{t}");
        // The last frame still shows the agent and the expression.
        assert!(t.contains('←') && t.contains("HAPPY"), "{t}");
    }

    #[test]
    fn no_affect_slot_says_why() {
        let now = Instant::now();
        let mut s = live(now);
        s.affect = None;
        s.affect_unavailable = Some("no free subscriber slot".into());
        let t = text(&s, now, 80, 24);
        assert!(t.contains("no expression: no free subscriber slot"), "{t}");
        assert!(t.contains('←'), "{t}");
    }

    #[test]
    fn every_size_draws_without_panicking_and_wide_maps_scale_up() {
        let now = Instant::now();
        let s = live(now);
        for (w, h) in [
            (1, 1),
            (19, 5),
            (20, 6),
            (40, 12),
            (60, 20),
            (80, 24),
            (200, 60),
        ] {
            let t = text(&s, now, w, h);
            assert_eq!(t.lines().count(), usize::from(h));
        }
        // 120×40: cells of 6×3; the agent at character (3.5·6, 3.5·3) = (21, 10).
        let t = text(&s, now, 120, 40);
        assert_eq!(at(&t, 1 + 21, 2 + 10), '←', "{t}");
        // Narrow (50 columns): the map above the information, still with the agent.
        let t = text(&s, now, 50, 40);
        assert!(t.contains('←') && t.contains("HAPPY"), "{t}");
    }

    #[test]
    fn through_a_terminal_backend() {
        let now = Instant::now();
        let s = live(now);
        let mut terminal = Terminal::new(TestBackend::new(80, 24)).unwrap();
        terminal
            .draw(|f| render(&s, now, f.area(), f.buffer_mut()))
            .unwrap();
        let t = buffer_text(terminal.backend().buffer());
        assert_eq!(t, text(&s, now, 80, 24));
        assert_eq!(at(&t, 15, 9), '←');
    }
}
