//! report.html: one self-contained page (inline CSS, SVG figures inlined,
//! links only to the PNG/SVG files beside it) under a Content-Security-Policy
//! that forbids every network fetch.

use std::fmt::Write;

use crate::plot::Figure;
use crate::svg::xml_escape;

/// A table of text cells.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TextTable {
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

/// A titled block of the report: paragraphs and an optional table.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Section {
    pub title: String,
    pub paragraphs: Vec<String>,
    pub table: Option<TextTable>,
}

/// The policy: nothing may be loaded from anywhere but inline styles and
/// images in the page itself or beside it.
pub const CSP: &str = "default-src 'none'; style-src 'unsafe-inline'; img-src 'self' data:";

const STYLE: &str = "body{font-family:DejaVu Sans,Arial,Helvetica,sans-serif;margin:2em auto;max-width:980px;\
color:#222;line-height:1.45}h1{font-size:1.6em;margin-bottom:0.1em}h2{font-size:1.2em;border-bottom:1px solid #ccc;\
margin-top:1.6em}table{border-collapse:collapse;margin:0.6em 0}td,th{border:1px solid #ccc;padding:3px 8px;\
text-align:right}th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}figure{margin:1.2em 0}\
figcaption{font-size:0.9em;color:#444}.sub{color:#555}svg{max-width:100%;height:auto;border:1px solid #eee}";

/// The page.
pub fn page(title: &str, subtitle: &str, sections: &[Section], figures: &[Figure], svgs: &[String]) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta http-equiv=\"Content-Security-Policy\" content=\"{CSP}\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>{}</h1>\n<p class=\"sub\">{}</p>\n",
        xml_escape(title),
        xml_escape(title),
        xml_escape(subtitle)
    );
    for s in sections {
        let _ = writeln!(h, "<h2>{}</h2>", xml_escape(&s.title));
        for p in &s.paragraphs {
            let _ = writeln!(h, "<p>{}</p>", xml_escape(p));
        }
        if let Some(t) = &s.table {
            h.push_str("<table>\n<tr>");
            for c in &t.header {
                let _ = write!(h, "<th>{}</th>", xml_escape(c));
            }
            h.push_str("</tr>\n");
            for r in &t.rows {
                h.push_str("<tr>");
                for c in r {
                    let _ = write!(h, "<td>{}</td>", xml_escape(c));
                }
                h.push_str("</tr>\n");
            }
            h.push_str("</table>\n");
        }
    }
    if !figures.is_empty() {
        h.push_str("<h2>Figures</h2>\n");
    }
    for (f, svg) in figures.iter().zip(svgs) {
        // Inline SVG in HTML needs no namespace declaration; dropping it keeps
        // the page free of any URL at all.
        let inline = svg.replacen(" xmlns=\"http://www.w3.org/2000/svg\"", "", 1);
        let _ = writeln!(
            h,
            "<figure id=\"fig-{id}\">\n{inline}<figcaption>{cap} \
             (<a href=\"plots/{id}.svg\">SVG</a>, <a href=\"plots/{id}.png\">PNG</a>)</figcaption>\n</figure>",
            id = f.id,
            cap = xml_escape(if f.caption.is_empty() { &f.title } else { &f.caption }),
        );
    }
    h.push_str("</body>\n</html>\n");
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::{Series, Style};

    #[test]
    fn page_is_offline_and_escaped() {
        let mut f = Figure::new("a", "A", "x", "y");
        f.series
            .push(Series::new("s", vec![0.0, 1.0], vec![1.0, 2.0], Style::Line));
        let svg = crate::svg::to_svg(&f);
        let sec = Section {
            title: "Fuel <l/100 km>".into(),
            paragraphs: vec!["a & b".into()],
            table: Some(TextTable {
                header: vec!["h".into()],
                rows: vec![vec!["1".into()]],
            }),
        };
        let p = page("T", "S", &[sec], &[f], &[svg]);
        assert!(!p.contains("http://") && !p.contains("https://"));
        assert!(p.contains("Content-Security-Policy") && p.contains("default-src 'none'"));
        assert!(p.contains("Fuel &lt;l/100 km&gt;") && p.contains("a &amp; b"));
        assert!(p.contains("<svg ") && p.contains("href=\"plots/a.png\""));
    }
}
