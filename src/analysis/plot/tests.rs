//! Unit tests of the figures.

use super::*;

/// A plot shaped like the paper's Fig. 6: returns against data size, one line per
/// learner, and the expert's return as a reference.
fn learners() -> LinePlot {
    let line = |name: &str, base: f64, slope: f64| Series {
        name: name.into(),
        points: [10.0, 20.0, 30.0, 40.0, 50.0]
            .iter()
            .map(|&n| (n, base + slope * n, 150.0 + 2.0 * n))
            .collect(),
    };
    LinePlot {
        title: "half-cheetah under TCN".into(),
        x_label: "training trajectories".into(),
        y_label: "return".into(),
        series: vec![
            line("BC", -5200.0, 10.0),
            line("DoubIL", -4600.0, 30.0),
            line("ResiduIL", -4500.0, 28.0),
        ],
        reference_lines: vec![("expert".into(), -2500.0)],
    }
}

/// [`learners`] rendered to `name` in a fresh folder (kept while the guard lives).
fn rendered(name: &str) -> (tempfile::TempDir, std::path::PathBuf, LinePlot) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    let plot = learners();
    plot.render(&path).unwrap();
    (dir, path, plot)
}

fn decode(path: &Path) -> (u32, u32, Vec<[u8; 3]>) {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    let pixels = buf[..info.buffer_size()]
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    (info.width, info.height, pixels)
}

#[test]
fn png_shows_every_series_and_reference_line() {
    let (_dir, path, plot) = rendered("learners.PNG");
    let (width, height, pixels) = decode(&path);
    assert_eq!((width, height), SIZE);
    let count = |c: RGBColor| pixels.iter().filter(|p| **p == [c.0, c.1, c.2]).count();
    for (i, s) in plot.series.iter().enumerate() {
        let n = count(COLOURS[i]);
        // A 2-px line across most of the chart, markers, bars and a legend sample.
        assert!(n > 500, "series {} has {n} pixels of its colour", s.name);
    }
    assert!(count(REFERENCE_COLOURS[0]) > 200, "reference line missing");
    // Text was drawn: dark pixels outside the lines' colours.
    assert!(pixels.iter().filter(|p| p.iter().all(|&v| v < 40)).count() > 1000);
}

#[test]
fn svg_carries_the_labels_and_legend() {
    let (_dir, path, _) = rendered("learners.svg");
    let svg = std::fs::read_to_string(&path).unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..40.min(svg.len())]);
    for text in [
        "half-cheetah under TCN", "training trajectories", "return", "BC", "DoubIL", "ResiduIL",
        "expert",
    ] {
        // plotters writes each text on its own line inside <text>.
        assert!(svg.contains(&format!("\n{text}\n")), "no text {text:?}");
    }
}

#[test]
fn bad_names_and_values_are_refused_before_drawing() {
    let dir = tempfile::tempdir().unwrap();
    let err = learners().render(&dir.path().join("plot.jpg")).unwrap_err();
    assert!(err.to_string().contains(".png or .svg"), "{err}");
    let mut nan = learners();
    nan.series[1].points[2].1 = f64::NAN;
    let err = nan.render(&dir.path().join("nan.png")).unwrap_err();
    assert!(err.to_string().contains("DoubIL"), "{err}");
    let mut negative = learners();
    negative.series[0].points[0].2 = -1.0;
    assert!(negative.render(&dir.path().join("neg.png")).is_err());
    let mut empty = learners();
    empty.series.iter_mut().for_each(|s| s.points.clear());
    let err = empty.render(&dir.path().join("empty.png")).unwrap_err();
    assert!(err.to_string().contains("no points"), "{err}");
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none());
}

#[test]
fn tick_labels_are_short() {
    assert_eq!(tick_label(&10.0), "10");
    assert_eq!(tick_label(&2.5), "2.5");
    assert_eq!(tick_label(&0.30000000000000004), "0.3");
    assert_eq!(tick_label(&-0.0), "0");
    assert_eq!(tick_label(&-4500.0), "-4500");
    assert_eq!(tick_label(&250000.0), "2.5e5");
    assert_eq!(tick_label(&0.0001), "1.0e-4");
}

#[test]
fn ranges_cover_error_bars_and_reference_lines() {
    let plot = learners();
    let (x, y) = plot.ranges();
    assert!(x.start < 10.0 && x.end > 50.0);
    // Lowest bar: -5100 - 170 at n = 10; highest: -4600 + 1500 + 250 at n = 50.
    assert!(y.start < -5270.0 && y.end > -2850.0, "{y:?}");
    let flat = padded([3.0, 3.0].into_iter(), 0.05);
    assert!(flat.start < 3.0 && flat.end > 3.0);
}
