//! Text views of the world for `affectrl world show` and `affectrl world percept`.

use affectrl_shared::{CellPos, Map, Pose};

/// The map with the agent drawn as an arrow of its heading, one character a cell.
pub fn draw(map: &Map, pose: Option<Pose>, cell_size: f32) -> String {
    let agent = pose.map(|p| {
        (
            CellPos::containing(p.x, p.y, cell_size),
            arrow(p.heading.index()),
        )
    });
    let mut out = String::new();
    for (i, line) in map.to_text().lines().enumerate() {
        for (j, ch) in line.chars().enumerate() {
            match agent {
                Some((c, a)) if c.row == i as i32 && c.col == j as i32 => out.push(a),
                _ => out.push(ch),
            }
        }
        out.push('\n');
    }
    out
}

/// An arrow for a heading (8 arrows for 16 headings, rounded).
fn arrow(h: u8) -> char {
    const ARROWS: [char; 8] = ['→', '↗', '↑', '↖', '←', '↙', '↓', '↘'];
    ARROWS[usize::from(h.div_ceil(2) % 8)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use affectrl_shared::Heading;

    #[test]
    fn agent_drawn_at_its_cell_with_heading_arrow() {
        let m = Map::default_map();
        let pose = Pose {
            x: 210.0,
            y: 70.0,
            heading: Heading::WEST,
        };
        let text = draw(&m, Some(pose), 20.0);
        assert_eq!(text.lines().nth(3).unwrap(), "####E.....←#");
    }
}
