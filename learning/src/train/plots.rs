//! PNG line charts: a policy run's `loss.png` (training and validation loss per epoch) and
//! `success.png` (evaluation success rate per epoch), a detector run's `loss.png`, both rewritten
//! after every epoch, and a rollout's error signal over its steps with the threshold.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use super::detector_trainer::DetectorEpochMetrics;
use super::trainer::EpochMetrics;

const SIZE: (u32, u32) = (800, 500);
/// DejaVu Sans Mono (its licence is beside it): plotters draws text with a registered font, so
/// the plots need no system fonts.
const FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSansMono.ttf");

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bundled file is a valid font: a failure here would show as missing text only.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("cannot draw a plot: {e}")
}

/// One line of a plot.
struct Line<'a> {
    label: &'a str,
    color: RGBColor,
    points: Vec<(f64, f64)>,
    /// A dot at every point (for few points, such as epochs).
    dots: bool,
}

/// The axes' descriptions.
struct Axes<'a> {
    x: &'a str,
    y: &'a str,
    /// Fixed y range; none: the data's.
    y_range: Option<(f64, f64)>,
}

fn plot(path: &Path, title: &str, axes: &Axes<'_>, lines: &[Line<'_>]) -> anyhow::Result<()> {
    register_font();
    let (w, h) = SIZE;
    let mut buffer = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let all = || lines.iter().flat_map(|l| l.points.iter());
        let x_max = all().map(|p| p.0).fold(1.0, f64::max);
        let (y_min, y_max) = axes.y_range.unwrap_or_else(|| {
            let lo = all().map(|p| p.1).fold(f64::INFINITY, f64::min);
            let hi = all().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
            if lo.is_finite() && hi > lo {
                (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
            } else {
                (lo - 1.0, lo + 1.0)
            }
        });
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, y_min..y_max)
            .map_err(err)?;
        chart.configure_mesh().x_desc(axes.x).y_desc(axes.y).draw().map_err(err)?;
        for line in lines {
            let color = line.color;
            chart
                .draw_series(LineSeries::new(line.points.iter().copied(), color.stroke_width(2)))
                .map_err(err)?
                .label(line.label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
            if line.dots {
                chart.draw_series(line.points.iter().map(|&p| Circle::new(p, 3, color.filled()))).map_err(err)?;
            }
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(err)?;
        root.present().map_err(err)?;
    }
    let image = image::RgbImage::from_raw(w, h, buffer).ok_or_else(|| err("buffer size"))?;
    let partial = path.with_extension("png.partial");
    image.save_with_format(&partial, image::ImageFormat::Png)?;
    std::fs::rename(&partial, path)?;
    Ok(())
}

/// The training line and, when any epoch has one, the validation line of `(epoch, training,
/// validation)` figures.
fn training_and_validation(epochs: impl Iterator<Item = (usize, f64, Option<f64>)>) -> Vec<Line<'static>> {
    let (mut train, mut valid) = (Vec::new(), Vec::new());
    for (epoch, t, v) in epochs {
        train.push((epoch as f64, t));
        valid.extend(v.map(|v| (epoch as f64, v)));
    }
    let mut lines = vec![Line { label: "training", color: BLUE, points: train, dots: true }];
    if !valid.is_empty() {
        lines.push(Line { label: "validation", color: RED, points: valid, dots: true });
    }
    lines
}

/// Writes `loss.png` and, once an evaluation has run, `success.png` into `out`.
pub fn write_plots(out: &Path, metrics: &[EpochMetrics]) -> anyhow::Result<()> {
    if metrics.is_empty() {
        return Ok(());
    }
    let lines = training_and_validation(metrics.iter().map(|m| (m.epoch, m.train_loss, m.valid_loss)));
    let axes = Axes { x: "epoch", y: "loss", y_range: None };
    plot(&out.join("loss.png"), "Loss (negative log-likelihood)", &axes, &lines)?;
    let success: Vec<_> = metrics.iter().filter_map(|m| Some((m.epoch as f64, 100.0 * m.success_rate?))).collect();
    if !success.is_empty() {
        let lines = [Line { label: "success", color: GREEN, points: success, dots: true }];
        let axes = Axes { x: "epoch", y: "success (%)", y_range: Some((0.0, 100.0)) };
        plot(&out.join("success.png"), "Evaluation success", &axes, &lines)?;
    }
    Ok(())
}

/// Writes a detector run's `loss.png` into `out`: the training and validation reconstruction
/// errors (the KL term is weighted 1e-5 and would not show).
pub fn write_detector_plots(out: &Path, metrics: &[DetectorEpochMetrics]) -> anyhow::Result<()> {
    if metrics.is_empty() {
        return Ok(());
    }
    let lines =
        training_and_validation(metrics.iter().map(|m| (m.epoch, m.train_reconstruction, m.valid_reconstruction)));
    let axes = Axes { x: "epoch", y: "mean squared error", y_range: None };
    plot(&out.join("loss.png"), "Detector reconstruction error", &axes, &lines)
}

/// Writes `path`: a rollout's error signal per step with the threshold it is compared with.
pub fn write_signal_plot(
    path: &Path,
    title: &str,
    signal: &str,
    values: &[(u32, f64)],
    threshold: f64,
) -> anyhow::Result<()> {
    let last = values.last().map_or(1.0, |v| f64::from(v.0));
    let lines = [
        Line {
            label: signal,
            color: BLUE,
            points: values.iter().map(|&(t, v)| (f64::from(t), v)).collect(),
            dots: false,
        },
        Line { label: "threshold", color: RED, points: vec![(0.0, threshold), (last, threshold)], dots: false },
    ];
    plot(path, title, &Axes { x: "step", y: signal, y_range: None }, &lines)
}
