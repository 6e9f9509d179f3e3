//! A small SVG writer for maps: truth and estimated landmarks, trajectories, base frames and
//! 95% covariance ellipses. (Hand-written rather than plotters: plotters' text needs a font
//! back end that loads system fonts, which headless CI machines lack.)

use nalgebra::Matrix2;
use slam2d::{Point2, Pose2};
use std::fmt::Write as _;

/// Colours for robots and maps.
pub const PALETTE: [&str; 8] =
    ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2"];

/// A landmark to draw, with its covariance if known.
pub type MarkedPoint = (Point2, Option<Matrix2<f64>>);

/// What to draw.
#[derive(Default)]
pub struct Figure {
    /// Title on top.
    pub title: String,
    /// Truth landmarks.
    pub truth: Vec<Point2>,
    /// Named true trajectories with a colour index (solid, light).
    pub trajectories: Vec<(String, usize, Vec<Point2>)>,
    /// Named estimated trajectories with a colour index (dashed).
    pub estimated: Vec<(String, usize, Vec<Point2>)>,
    /// Named landmark sets with a colour index and optional covariances.
    pub maps: Vec<(String, usize, Vec<MarkedPoint>)>,
    /// Base frames: name, colour index, pose.
    pub bases: Vec<(String, usize, Pose2)>,
    /// Rectangles (occluders).
    pub boxes: Vec<[f64; 4]>,
}

impl Figure {
    /// Renders to SVG text.
    pub fn render(&self) -> String {
        let mut pts: Vec<Point2> = self.truth.clone();
        pts.extend(self.trajectories.iter().flat_map(|t| t.2.iter().copied()));
        pts.extend(self.estimated.iter().flat_map(|t| t.2.iter().copied()));
        pts.extend(self.maps.iter().flat_map(|m| m.2.iter().map(|p| p.0)));
        pts.extend(self.bases.iter().map(|b| b.2.translation()));
        for b in &self.boxes {
            pts.push(Point2::new(b[0], b[1]));
            pts.push(Point2::new(b[2], b[3]));
        }
        if pts.is_empty() {
            pts.push(Point2::zeros());
        }
        let (mut x0, mut y0, mut x1, mut y1) =
            (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for p in &pts {
            x0 = x0.min(p.x);
            y0 = y0.min(p.y);
            x1 = x1.max(p.x);
            y1 = y1.max(p.y);
        }
        let span = (x1 - x0).max(y1 - y0).max(1.0);
        let margin = 0.06 * span;
        let (x0, y0) = (x0 - margin, y0 - margin);
        let (w_world, h_world) = (x1 - x0 + margin, y1 - y0 + margin);
        let width = 900.0;
        let scale = width / w_world.max(h_world * 0.75);
        let (w, h) = (w_world * scale, h_world * scale);
        let legend_h = 24.0
            * (1 + self.maps.len() + self.trajectories.len().min(8) + self.estimated.len().min(8)) as f64;
        let top = 40.0;
        let total_h = h + top + legend_h.max(40.0) + 10.0;
        let tx = |p: &Point2| ((p.x - x0) * scale, top + h - (p.y - y0) * scale);
        let mut s = String::new();
        let _ = writeln!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{:.0}" height="{:.0}" viewBox="0 0 {:.0} {:.0}" font-family="Helvetica, Arial, sans-serif">"#,
            w, total_h, w, total_h
        );
        let _ = writeln!(s, r##"<rect x="0" y="0" width="{w:.0}" height="{total_h:.0}" fill="#ffffff"/>"##);
        let _ =
            writeln!(s, r##"<text x="12" y="26" font-size="16" fill="#222">{}</text>"##, escape(&self.title));
        // Grid every "nice" step.
        let step = nice_step(span / 8.0);
        let mut gx = (x0 / step).ceil() * step;
        while gx <= x0 + w_world {
            let (px, _) = tx(&Point2::new(gx, y0));
            let _ = writeln!(
                s,
                r##"<line x1="{px:.1}" y1="{top:.1}" x2="{px:.1}" y2="{:.1}" stroke="#eeeeee"/><text x="{:.1}" y="{:.1}" font-size="10" fill="#999">{}</text>"##,
                top + h,
                px + 2.0,
                top + h - 3.0,
                tick(gx)
            );
            gx += step;
        }
        let mut gy = (y0 / step).ceil() * step;
        while gy <= y0 + h_world {
            let (_, py) = tx(&Point2::new(x0, gy));
            let _ = writeln!(
                s,
                r##"<line x1="0" y1="{py:.1}" x2="{w:.1}" y2="{py:.1}" stroke="#eeeeee"/><text x="2" y="{:.1}" font-size="10" fill="#999">{}</text>"##,
                py - 2.0,
                tick(gy)
            );
            gy += step;
        }
        for b in &self.boxes {
            let (ax, ay) = tx(&Point2::new(b[0], b[3]));
            let _ = writeln!(
                s,
                r##"<rect x="{ax:.1}" y="{ay:.1}" width="{:.1}" height="{:.1}" fill="#dddddd" stroke="#aaaaaa"/>"##,
                (b[2] - b[0]) * scale,
                (b[3] - b[1]) * scale
            );
        }
        // True paths solid and light, estimated paths dashed.
        let paths = self.trajectories.iter().map(|t| (t, r#"stroke-width="1.5" stroke-opacity="0.6""#));
        let paths =
            paths.chain(self.estimated.iter().map(|t| (t, r#"stroke-width="1.2" stroke-dasharray="5,3""#)));
        for ((_, c, traj), style) in paths {
            let pts: Vec<String> = traj
                .iter()
                .map(|p| {
                    let (a, b) = tx(p);
                    format!("{a:.1},{b:.1}")
                })
                .collect();
            let colour = PALETTE[c % PALETTE.len()];
            let _ = writeln!(
                s,
                r#"<polyline points="{}" fill="none" stroke="{colour}" {style}/>"#,
                pts.join(" ")
            );
        }
        for p in &self.truth {
            let (a, b) = tx(p);
            let _ = writeln!(
                s,
                r##"<circle cx="{a:.1}" cy="{b:.1}" r="5" fill="none" stroke="#555555" stroke-width="1.2"/>"##
            );
        }
        for (_, c, points) in &self.maps {
            let colour = PALETTE[c % PALETTE.len()];
            for (p, cov) in points {
                let (a, b) = tx(p);
                if let Some(cov) = cov {
                    // 95% ellipse: chi-square(2) = 5.991.
                    let eig = nalgebra::SymmetricEigen::new(*cov);
                    let (l1, l2) = (eig.eigenvalues[0].max(0.0), eig.eigenvalues[1].max(0.0));
                    let v = eig.eigenvectors.column(0);
                    let angle = -v[1].atan2(v[0]).to_degrees();
                    let (r1, r2) = ((5.991 * l1).sqrt() * scale, (5.991 * l2).sqrt() * scale);
                    let _ = writeln!(
                        s,
                        r#"<ellipse cx="{a:.2}" cy="{b:.2}" rx="{:.2}" ry="{:.2}" transform="rotate({angle:.2} {a:.2} {b:.2})" fill="{colour}" fill-opacity="0.15" stroke="{colour}" stroke-width="0.8"/>"#,
                        r1.max(0.5),
                        r2.max(0.5)
                    );
                }
                let _ = writeln!(
                    s,
                    r#"<path d="M{:.1},{:.1} L{:.1},{:.1} M{:.1},{:.1} L{:.1},{:.1}" stroke="{colour}" stroke-width="1.8"/>"#,
                    a - 3.5,
                    b - 3.5,
                    a + 3.5,
                    b + 3.5,
                    a - 3.5,
                    b + 3.5,
                    a + 3.5,
                    b - 3.5
                );
            }
        }
        for (name, c, pose) in &self.bases {
            let colour = PALETTE[c % PALETTE.len()];
            let (a, b) = tx(&pose.translation());
            let tip = pose.transform_from(&Point2::new(span * 0.03, 0.0));
            let (ta, tb) = tx(&tip);
            let _ = writeln!(
                s,
                r#"<line x1="{a:.1}" y1="{b:.1}" x2="{ta:.1}" y2="{tb:.1}" stroke="{colour}" stroke-width="2.5"/><rect x="{:.1}" y="{:.1}" width="8" height="8" fill="{colour}"/><text x="{:.1}" y="{:.1}" font-size="12" fill="{colour}">{}</text>"#,
                a - 4.0,
                b - 4.0,
                a + 7.0,
                b - 7.0,
                escape(name)
            );
        }
        // Legend.
        let mut ly = top + h + 22.0;
        let _ = writeln!(
            s,
            r##"<circle cx="20" cy="{:.1}" r="5" fill="none" stroke="#555555"/><text x="32" y="{:.1}" font-size="13" fill="#333">truth landmarks</text>"##,
            ly - 4.0,
            ly
        );
        for (name, c, _) in &self.maps {
            ly += 22.0;
            let _ = writeln!(
                s,
                r##"<path d="M16,{:.1} L24,{:.1} M16,{:.1} L24,{:.1}" stroke="{}" stroke-width="2"/><text x="32" y="{:.1}" font-size="13" fill="#333">{}</text>"##,
                ly - 8.0,
                ly,
                ly,
                ly - 8.0,
                PALETTE[c % PALETTE.len()],
                ly,
                escape(name)
            );
        }
        for (name, c, _) in self.estimated.iter().take(8) {
            ly += 22.0;
            let _ = writeln!(
                s,
                r##"<line x1="14" y1="{:.1}" x2="26" y2="{:.1}" stroke="{}" stroke-width="2" stroke-dasharray="4,2"/><text x="32" y="{:.1}" font-size="13" fill="#333">{}</text>"##,
                ly - 4.0,
                ly - 4.0,
                PALETTE[c % PALETTE.len()],
                ly,
                escape(name)
            );
        }
        for (name, c, _) in self.trajectories.iter().take(8) {
            ly += 22.0;
            let _ = writeln!(
                s,
                r##"<line x1="14" y1="{:.1}" x2="26" y2="{:.1}" stroke="{}" stroke-width="2"/><text x="32" y="{:.1}" font-size="13" fill="#333">{}</text>"##,
                ly - 4.0,
                ly - 4.0,
                PALETTE[c % PALETTE.len()],
                ly,
                escape(name)
            );
        }
        s.push_str("</svg>\n");
        s
    }
}

fn tick(v: f64) -> String {
    let r = (v * 1e6).round() / 1e6 + 0.0;
    format!("{r}")
}

fn nice_step(raw: f64) -> f64 {
    let p = 10f64.powf(raw.max(1e-9).log10().floor());
    for m in [1.0, 2.0, 5.0, 10.0] {
        if m * p >= raw {
            return m * p;
        }
    }
    10.0 * p
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}
