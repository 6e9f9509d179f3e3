//! Reading and writing the lines of the format: the tokenizer that names file and line, points and
//! poses, information matrices.

use crate::error::{Result, Slam2dError};
use crate::geometry::{Point2, Pose2};
use factorgraph::NoiseModel;
use nalgebra::{DMatrix, Matrix2, Matrix3};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

pub(super) struct Line<'a> {
    pub(super) number: usize,
    pub(super) fields: Vec<&'a str>,
}

pub(super) struct Parser<'a> {
    pub(super) path: &'a Path,
}

impl Parser<'_> {
    pub(super) fn err(&self, line: usize, message: impl Into<String>) -> Slam2dError {
        Slam2dError::Format { path: self.path.to_path_buf(), line, message: message.into() }
    }

    pub(super) fn lines<'t>(&self, text: &'t str) -> Vec<Line<'t>> {
        text.lines()
            .enumerate()
            .filter_map(|(i, l)| {
                let t = l.trim();
                if t.is_empty() || t.starts_with('#') {
                    None
                } else {
                    Some(Line { number: i + 1, fields: t.split_whitespace().collect() })
                }
            })
            .collect()
    }

    pub(super) fn arity(&self, l: &Line<'_>, n: usize, names: &str) -> Result<()> {
        if l.fields.len() != n + 1 {
            return Err(self.err(
                l.number,
                format!("{} takes {n} fields ({names}), found {}", l.fields[0], l.fields.len() - 1),
            ));
        }
        Ok(())
    }

    pub(super) fn id(&self, l: &Line<'_>, k: usize) -> Result<u64> {
        let s = l.fields[k];
        s.parse::<u64>().map_err(|_| {
            self.err(
                l.number,
                format!("field {k} of {}: {s:?} is not a non-negative integer id", l.fields[0]),
            )
        })
    }

    pub(super) fn num(&self, l: &Line<'_>, k: usize) -> Result<f64> {
        let s = l.fields[k];
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(self.err(l.number, format!("field {k} of {}: {s:?} is not finite", l.fields[0]))),
            Err(_) => Err(self.err(l.number, format!("field {k} of {}: {s:?} is not a number", l.fields[0]))),
        }
    }

    pub(super) fn info3(&self, l: &Line<'_>, k: usize) -> Result<Matrix3<f64>> {
        let v: Vec<f64> = (k..k + 6).map(|i| self.num(l, i)).collect::<Result<_>>()?;
        let m = Matrix3::new(v[0], v[1], v[2], v[1], v[3], v[4], v[2], v[4], v[5]);
        self.check_pd(l, DMatrix::from_column_slice(3, 3, m.as_slice()))?;
        Ok(m)
    }

    pub(super) fn info2(&self, l: &Line<'_>, k: usize) -> Result<Matrix2<f64>> {
        let v: Vec<f64> = (k..k + 3).map(|i| self.num(l, i)).collect::<Result<_>>()?;
        let m = Matrix2::new(v[0], v[1], v[1], v[2]);
        self.check_pd(l, DMatrix::from_column_slice(2, 2, m.as_slice()))?;
        Ok(m)
    }

    pub(super) fn check_pd(&self, l: &Line<'_>, m: DMatrix<f64>) -> Result<()> {
        NoiseModel::from_information(&m).map(|_| ()).map_err(|_| {
            self.err(l.number, format!("the information matrix of {} is not positive definite", l.fields[0]))
        })
    }

    pub(super) fn sigma(&self, l: &Line<'_>, k: usize, what: &str) -> Result<f64> {
        let s = self.num(l, k)?;
        if s <= 0.0 {
            return Err(self.err(l.number, format!("{what} sigma must be > 0, found {s}")));
        }
        Ok(s)
    }
}

pub(super) fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| Slam2dError::Io { path: path.to_path_buf(), source })
}

pub(super) fn write_text(path: &Path, text: &str) -> Result<()> {
    super::write_atomic(path, text).map_err(|source| Slam2dError::Io { path: path.to_path_buf(), source })
}

pub(super) fn parse_points(path: &Path, text: &str) -> Result<BTreeMap<u64, Point2>> {
    let p = Parser { path };
    let mut out = BTreeMap::new();
    for l in p.lines(text) {
        if l.fields[0] != "VERTEX_XY" {
            return Err(p.err(l.number, format!("expected VERTEX_XY, found {:?}", l.fields[0])));
        }
        p.arity(&l, 3, "id x y")?;
        let id = p.id(&l, 1)?;
        if out.insert(id, Point2::new(p.num(&l, 2)?, p.num(&l, 3)?)).is_some() {
            return Err(p.err(l.number, format!("duplicate VERTEX_XY {id}")));
        }
    }
    Ok(out)
}

/// A file of poses (truth, trajectories): each line of `header` as a `#` comment, then a
/// `VERTEX_SE2 id x y theta` line per pose.
pub fn format_poses(poses: &BTreeMap<u64, Pose2>, header: &str) -> String {
    let mut s = String::new();
    for h in header.lines() {
        let _ = writeln!(s, "# {h}");
    }
    for (id, p) in poses {
        let _ = writeln!(s, "VERTEX_SE2 {id} {} {} {}", p.x, p.y, p.theta);
    }
    s
}

pub(super) fn parse_poses(path: &Path, text: &str) -> Result<BTreeMap<u64, Pose2>> {
    let p = Parser { path };
    let mut out = BTreeMap::new();
    for l in p.lines(text) {
        if l.fields[0] != "VERTEX_SE2" {
            return Err(p.err(l.number, format!("expected VERTEX_SE2, found {:?}", l.fields[0])));
        }
        p.arity(&l, 4, "id x y theta")?;
        let id = p.id(&l, 1)?;
        if out.insert(id, Pose2::new(p.num(&l, 2)?, p.num(&l, 3)?, p.num(&l, 4)?)).is_some() {
            return Err(p.err(l.number, format!("duplicate VERTEX_SE2 {id}")));
        }
    }
    Ok(out)
}

pub(super) fn fmt_info3(s: &mut String, m: &Matrix3<f64>) {
    let _ = write!(s, " {} {} {} {} {} {}", m[(0, 0)], m[(0, 1)], m[(0, 2)], m[(1, 1)], m[(1, 2)], m[(2, 2)]);
}

pub(super) fn fmt_info2(s: &mut String, m: &Matrix2<f64>) {
    let _ = write!(s, " {} {} {}", m[(0, 0)], m[(0, 1)], m[(1, 1)]);
}
