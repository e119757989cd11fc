//! The SVG backend: a figure as a self-contained SVG document (no fonts,
//! scripts or links to fetch; text uses the viewer's sans-serif).

use std::fmt::Write;

use crate::plot::{draw, Anchor, Canvas, Figure, Font, Rgb, HEIGHT, WIDTH};

/// Escapes text for XML content and attributes.
pub fn xml_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c if (c as u32) < 0x20 && c != '\n' && c != '\t' => {}
            c => o.push(c),
        }
    }
    o
}

struct Svg {
    body: String,
}

impl Canvas for Svg {
    fn size(&self) -> (f64, f64) {
        (WIDTH, HEIGHT)
    }
    fn polyline(&mut self, pts: &[(f64, f64)], color: Rgb, width: f64, dashed: bool) {
        let _ = write!(
            self.body,
            "<polyline fill=\"none\" stroke=\"{}\" stroke-width=\"{width}\"",
            color.hex()
        );
        if dashed {
            self.body.push_str(" stroke-dasharray=\"6 4\"");
        }
        self.body.push_str(" points=\"");
        for (x, y) in pts {
            let _ = write!(self.body, "{x:.1},{y:.1} ");
        }
        self.body.push_str("\"/>\n");
    }
    fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, fill: Rgb) {
        let _ = writeln!(
            self.body,
            "<rect x=\"{x:.1}\" y=\"{y:.1}\" width=\"{w:.1}\" height=\"{h:.1}\" fill=\"{}\"/>",
            fill.hex()
        );
    }
    fn dot(&mut self, x: f64, y: f64, r: f64, fill: Rgb) {
        let _ = writeln!(
            self.body,
            "<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"{r}\" fill=\"{}\" fill-opacity=\"0.7\"/>",
            fill.hex()
        );
    }
    fn text(&mut self, x: f64, y: f64, s: &str, font: Font) {
        let (size, anchor, vertical, color) = (font.size, font.anchor, font.vertical, font.color);
        let a = match anchor {
            Anchor::Start => "start",
            Anchor::Middle => "middle",
            Anchor::End => "end",
        };
        let rot = if vertical {
            format!(" transform=\"rotate(-90 {x:.1} {y:.1})\"")
        } else {
            String::new()
        };
        let _ = writeln!(
            self.body,
            "<text x=\"{x:.1}\" y=\"{y:.1}\" font-size=\"{size}\" text-anchor=\"{a}\" fill=\"{}\"{rot}>{}</text>",
            color.hex(),
            xml_escape(s)
        );
    }
}

/// The figure as an SVG document.
pub fn to_svg(fig: &Figure) -> String {
    let mut c = Svg { body: String::new() };
    draw(fig, &mut c);
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" \
         font-family=\"DejaVu Sans, Arial, Helvetica, sans-serif\" role=\"img\" aria-label=\"{}\">\n\
         <title>{}</title>\n{}</svg>\n",
        xml_escape(&fig.title),
        xml_escape(&fig.title),
        c.body,
        w = WIDTH,
        h = HEIGHT,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::{Series, Style};

    #[test]
    fn svg_has_series_and_escaped_labels() {
        let mut f = Figure::new("t", "soc <optimal> & more", "time [s]", "soc [-]");
        f.series.push(Series::new(
            "a",
            vec![0.0, 1.0, 2.0],
            vec![0.5, f64::NAN, 0.6],
            Style::Line,
        ));
        f.series
            .push(Series::new("b", vec![0.0, 2.0], vec![0.4, 0.7], Style::Step));
        let s = to_svg(&f);
        assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
        assert!(s.contains("soc &lt;optimal&gt; &amp; more"));
        assert!(!s.contains("NaN"));
        assert_eq!(s.matches("<polyline fill=\"none\" stroke=\"#d55e00\"").count(), 1);
    }
}
