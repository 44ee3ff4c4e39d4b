//! Text for the plots: a 5 × 7 bitmap font (digits, lower-case letters, the
//! few capitals and symbols the labels use, θ and α), drawn on lcbc-sim's
//! [`Canvas`] in whole pixels at an integer scale, left to right or bottom
//! to top. Also "nice" axis ticks and their labels.
//!
//! A character without a glyph is drawn as a hollow box, so a missing glyph
//! shows in the picture instead of vanishing; the tests check the labels the
//! plots draw (axis labels, titles, colour-bar and heading labels).

use lcbc_sim::render::{Canvas, Rgb};

/// Rows of a glyph, top to bottom, 5 columns each (`#` = ink).
type Glyph = [&'static str; 7];

const BOX: Glyph = [
    "#####", "#...#", "#...#", "#...#", "#...#", "#...#", "#####",
];

/// The font: every character with a glyph.
#[rustfmt::skip]
const GLYPHS: &[(char, Glyph)] = &[
    (' ', [".....", ".....", ".....", ".....", ".....", ".....", "....."]),
    ('0', [".###.", "#...#", "#..##", "#.#.#", "##..#", "#...#", ".###."]),
    ('1', ["..#..", ".##..", "..#..", "..#..", "..#..", "..#..", ".###."]),
    ('2', [".###.", "#...#", "....#", "...#.", "..#..", ".#...", "#####"]),
    ('3', ["####.", "....#", "....#", ".###.", "....#", "....#", "####."]),
    ('4', ["...#.", "..##.", ".#.#.", "#..#.", "#####", "...#.", "...#."]),
    ('5', ["#####", "#....", "####.", "....#", "....#", "#...#", ".###."]),
    ('6', ["..##.", ".#...", "#....", "####.", "#...#", "#...#", ".###."]),
    ('7', ["#####", "....#", "...#.", "..#..", ".#...", ".#...", ".#..."]),
    ('8', [".###.", "#...#", "#...#", ".###.", "#...#", "#...#", ".###."]),
    ('9', [".###.", "#...#", "#...#", ".####", "....#", "...#.", ".##.."]),
    ('-', [".....", ".....", ".....", "#####", ".....", ".....", "....."]),
    ('−', [".....", ".....", ".....", "#####", ".....", ".....", "....."]),
    ('+', [".....", "..#..", "..#..", "#####", "..#..", "..#..", "....."]),
    ('±', ["..#..", "..#..", "#####", "..#..", "..#..", ".....", "#####"]),
    ('.', [".....", ".....", ".....", ".....", ".....", ".##..", ".##.."]),
    (',', [".....", ".....", ".....", ".....", ".##..", "..#..", ".#..."]),
    (':', [".....", ".##..", ".##..", ".....", ".##..", ".##..", "....."]),
    ('(', ["...#.", "..#..", ".#...", ".#...", ".#...", "..#..", "...#."]),
    (')', [".#...", "..#..", "...#.", "...#.", "...#.", "..#..", ".#..."]),
    ('/', ["....#", "....#", "...#.", "..#..", ".#...", "#....", "#...."]),
    ('=', [".....", ".....", "#####", ".....", "#####", ".....", "....."]),
    ('°', [".##..", "#..#.", "#..#.", ".##..", ".....", ".....", "....."]),
    ('·', [".....", ".....", ".....", "..#..", ".....", ".....", "....."]),
    ('θ', [".###.", "#...#", "#...#", "#####", "#...#", "#...#", ".###."]),
    ('α', [".....", ".....", ".##.#", "#..#.", "#..#.", "#..#.", ".##.#"]),
    ('A', [".###.", "#...#", "#...#", "#####", "#...#", "#...#", "#...#"]),
    ('B', ["####.", "#...#", "#...#", "####.", "#...#", "#...#", "####."]),
    ('C', [".###.", "#...#", "#....", "#....", "#....", "#...#", ".###."]),
    ('D', ["###..", "#..#.", "#...#", "#...#", "#...#", "#..#.", "###.."]),
    ('N', ["#...#", "#...#", "##..#", "#.#.#", "#..##", "#...#", "#...#"]),
    ('U', ["#...#", "#...#", "#...#", "#...#", "#...#", "#...#", ".###."]),
    ('a', [".....", ".....", ".###.", "....#", ".####", "#...#", ".####"]),
    ('b', ["#....", "#....", "#.##.", "##..#", "#...#", "#...#", "####."]),
    ('c', [".....", ".....", ".###.", "#....", "#....", "#...#", ".###."]),
    ('d', ["....#", "....#", ".##.#", "#..##", "#...#", "#...#", ".####"]),
    ('e', [".....", ".....", ".###.", "#...#", "#####", "#....", ".###."]),
    ('f', ["..##.", ".#..#", ".#...", "###..", ".#...", ".#...", ".#..."]),
    ('g', [".....", ".....", ".####", "#...#", ".####", "....#", "####."]),
    ('h', ["#....", "#....", "#.##.", "##..#", "#...#", "#...#", "#...#"]),
    ('i', ["..#..", ".....", ".##..", "..#..", "..#..", "..#..", ".###."]),
    ('j', ["...#.", ".....", "..##.", "...#.", "...#.", "#..#.", ".##.."]),
    ('k', ["#....", "#....", "#..#.", "#.#..", "##...", "#.#..", "#..#."]),
    ('l', [".##..", "..#..", "..#..", "..#..", "..#..", "..#..", ".###."]),
    ('m', [".....", ".....", "##.#.", "#.#.#", "#.#.#", "#...#", "#...#"]),
    ('n', [".....", ".....", "#.##.", "##..#", "#...#", "#...#", "#...#"]),
    ('o', [".....", ".....", ".###.", "#...#", "#...#", "#...#", ".###."]),
    ('p', [".....", ".....", "####.", "#...#", "####.", "#....", "#...."]),
    ('q', [".....", ".....", ".##.#", "#..##", ".####", "....#", "....#"]),
    ('r', [".....", ".....", "#.##.", "##..#", "#....", "#....", "#...."]),
    ('s', [".....", ".....", ".###.", "#....", ".###.", "....#", "####."]),
    ('t', [".#...", ".#...", "###..", ".#...", ".#...", ".#..#", "..##."]),
    ('u', [".....", ".....", "#...#", "#...#", "#...#", "#..##", ".##.#"]),
    ('v', [".....", ".....", "#...#", "#...#", "#...#", ".#.#.", "..#.."]),
    ('w', [".....", ".....", "#...#", "#...#", "#.#.#", "#.#.#", ".#.#."]),
    ('x', [".....", ".....", "#...#", ".#.#.", "..#..", ".#.#.", "#...#"]),
    ('y', [".....", ".....", "#...#", "#...#", ".####", "....#", ".###."]),
    ('z', [".....", ".....", "#####", "...#.", "..#..", ".#...", "#####"]),
];

fn glyph(c: char) -> Option<Glyph> {
    GLYPHS.iter().find(|(k, _)| *k == c).map(|(_, g)| *g)
}

/// Whether every character of `s` has a glyph (the tests check the labels).
#[cfg(test)]
pub fn drawable(s: &str) -> bool {
    s.chars().all(|c| glyph(c).is_some())
}

/// Height of a line of text at `scale` (0 counts as 1), pixels.
pub fn height(scale: usize) -> usize {
    7 * scale.max(1)
}

/// Width of `s` at `scale` (0 counts as 1, as in [`draw`]), pixels (glyphs
/// 5 wide, 1 apart).
pub fn width(s: &str, scale: usize) -> usize {
    let n = s.chars().count();
    (n * 6).saturating_sub(1) * scale.max(1)
}

/// Which way the text reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dir {
    /// Left to right; `(x, y)` is the top-left corner.
    Right,
    /// Bottom to top (turned a quarter left); `(x, y)` is the bottom-left corner.
    Up,
}

/// Draws `s` at `(x, y)` (see [`Dir`]); pixels outside the canvas are skipped.
pub fn draw(c: &mut Canvas, x: f64, y: f64, s: &str, scale: usize, dir: Dir, colour: Rgb) {
    let k = scale.max(1) as f64;
    for (n, ch) in s.chars().enumerate() {
        let g = glyph(ch).unwrap_or(BOX);
        for (row, bits) in g.iter().enumerate() {
            for (col, b) in bits.bytes().enumerate() {
                if b != b'#' {
                    continue;
                }
                // position along and across the line, in glyph pixels
                let (along, across) = ((n * 6 + col) as f64, row as f64);
                let (px, py) = match dir {
                    Dir::Right => (x + along * k, y + across * k),
                    Dir::Up => (x + across * k, y - (along + 1.0) * k),
                };
                c.rect([px, py], [px + k, py + k], colour);
            }
        }
    }
}

/// Ticks for `[lo, hi]`: the multiples of a step of 1, 2 or 5 × 10ⁿ inside
/// the range (ends included, to rounding), at most `max_n` of them (at
/// least 2 allowed), and the step.
pub fn ticks(lo: f64, hi: f64, max_n: usize) -> (Vec<f64>, f64) {
    let span = hi - lo;
    if !(span.is_finite() && span > 0.0) {
        return (if lo.is_finite() { vec![lo] } else { vec![] }, 1.0);
    }
    let raw = span / max_n.max(2) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| (span / s).floor() + 1.0 <= max_n.max(2) as f64)
        .unwrap_or(10.0 * mag);
    // a tick on an end survives rounding (-0.6 / 0.2 = -2.9999999999999996)
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    let v = (first..=last)
        .map(|i| {
            let t = i as f64 * step;
            if t.abs() < step * 1e-9 {
                0.0
            } else {
                t
            }
        })
        .collect();
    (v, step)
}

/// A tick value as text, with as many decimals as `step` needs.
pub fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    let s = format!("{v:.decimals$}");
    // "-0" and "-0.0" read as zero
    if s.trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

/// A colour-scale bound as short text: 3 significant digits below 1000,
/// whole numbers up to 10⁵, an exponent outside [10⁻³, 10⁵).
pub fn value_label(v: f64) -> String {
    if v.is_nan() {
        return "NaN".into();
    }
    if v.is_infinite() {
        return if v > 0.0 { "inf".into() } else { "-inf".into() };
    }
    let a = v.abs();
    if a == 0.0 {
        return "0".into();
    }
    if (1e-3..1e5).contains(&a) {
        let digits = (2 - a.log10().floor() as i64).max(0) as usize;
        let s = format!("{v:.digits$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    } else {
        format!("{v:.2e}")
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn every_glyph_is_5_by_7_and_listed_once() {
        for (c, g) in GLYPHS {
            let ok = g
                .iter()
                .all(|r| r.len() == 5 && r.bytes().all(|b| b == b'#' || b == b'.'));
            assert!(ok, "{c}");
            assert_eq!(GLYPHS.iter().filter(|(k, _)| k == c).count(), 1, "{c}");
        }
        assert!(drawable(" 0123456789-−+.θαabcdefghijklmnopqrstuvwxyzB"));
        assert!(!drawable("é"));
    }

    #[test]
    fn text_lands_where_its_width_says() {
        let (w, h) = (40, 20);
        let mut buf = vec![255u8; w * h * 3];
        let mut c = Canvas::new(&mut buf, w, h).unwrap();
        draw(&mut c, 2.0, 3.0, "1-1", 1, Dir::Right, Rgb([0, 0, 0]));
        let ink: Vec<(usize, usize)> = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .filter(|&(x, y)| buf[(y * w + x) * 3] < 128)
            .collect();
        let xs = ink.iter().map(|p| p.0);
        let ys = ink.iter().map(|p| p.1);
        // "1" starts in column 1 of its glyph, the last "1" ends in column 3
        assert_eq!(xs.clone().min(), Some(2 + 1));
        assert_eq!(xs.max(), Some(2 + width("1-1", 1) - 2));
        assert_eq!(
            (ys.clone().min(), ys.max()),
            (Some(3), Some(3 + height(1) - 1))
        );
    }

    #[test]
    fn upward_text_is_the_transpose() {
        let (w, h) = (20, 40);
        let mut buf = vec![255u8; w * h * 3];
        let mut c = Canvas::new(&mut buf, w, h).unwrap();
        draw(&mut c, 1.0, 30.0, "7", 2, Dir::Up, Rgb([0, 0, 0]));
        // the top row of "7" is ink across: the leftmost two columns, rows 20..30
        for y in 20..30 {
            assert!(buf[(y * w + 1) * 3] < 128, "row {y}");
        }
        assert!(buf[(19 * w + 1) * 3] > 128);
    }

    #[test]
    fn nice_ticks() {
        let (t, s) = ticks(-std::f64::consts::PI, std::f64::consts::PI, 8);
        assert_eq!(s, 1.0);
        assert_eq!(t, vec![-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0]);
        let (t, s) = ticks(-3.5, 3.5, 8);
        assert_eq!((t.len(), s), (7, 1.0));
        let (t, s) = ticks(-1.5, 1.5, 8);
        assert_eq!(s, 0.5);
        assert_eq!(t.first(), Some(&-1.5));
        assert_eq!(tick_label(-0.0, 0.5), "0.0");
        assert_eq!(tick_label(-1.5, 0.5), "-1.5");
        assert_eq!(tick_label(2.0, 1.0), "2");
        assert_eq!(ticks(1.0, 1.0, 5).0, vec![1.0]);
        // ends that are multiples of the step are ticks despite rounding
        assert_eq!(ticks(-0.6, 0.6, 8).0.len(), 7);
        assert!(ticks(f64::NAN, 1.0, 5).0.is_empty());
    }

    #[test]
    fn value_labels() {
        assert_eq!(value_label(0.0), "0");
        assert_eq!(value_label(1.2345), "1.23");
        assert_eq!(value_label(-0.01234), "-0.0123");
        assert_eq!(value_label(123.4), "123");
        assert_eq!(value_label(2.0), "2");
        assert_eq!(value_label(1.0e7), "1.00e7");
        assert_eq!(value_label(f64::NAN), "NaN");
        assert_eq!(value_label(f64::NEG_INFINITY), "-inf");
    }
}
