//! Figures (SVG and PNG) drawn only from files the sweep wrote: `table1.csv`, traces, estimates.

use crate::stats::CellStats;
use crate::table1::DATASETS;
use plotters::coord::Shift;
use plotters::prelude::*;
use posegraph::PoseGraph;
use std::error::Error;
use std::path::{Path, PathBuf};

type Res<T> = Result<T, Box<dyn Error>>;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the bundled DejaVu Sans (plotters' `ab_glyph` text backend needs no system fonts).
fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// The ten "tab10" colours, so plots of up to ten series (e.g. `pgo scaling`'s solver x thread
/// lines) never repeat one.
pub(crate) const COLORS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Draws `$body` (with `$area` bound to the root area) into `<stem>.svg` and `<stem>.png`; evaluates
/// to both paths.
macro_rules! both {
    ($stem:expr, $size:expr, |$area:ident| $body:expr) => {{
        register_font();
        let stem: &Path = $stem;
        let svg = stem.with_extension("svg");
        let png = stem.with_extension("png");
        {
            let $area = SVGBackend::new(&svg, $size).into_drawing_area();
            $area.fill(&WHITE)?;
            $body?;
            $area.present()?;
        }
        {
            let $area = BitMapBackend::new(&png, $size).into_drawing_area();
            $area.fill(&WHITE)?;
            $body?;
            $area.present()?;
        }
        Ok(vec![svg, png])
    }};
}

/// The legend's size as fractions `(width, height)` of the plotting area (`plot_px` pixels), for
/// 14-pixel labels.
fn legend_box(series: &[Series], plot_px: (f64, f64)) -> (f64, f64) {
    let chars = series
        .iter()
        .map(|s| s.name.chars().count())
        .max()
        .unwrap_or(0);
    let w = (chars as f64 * 7.5 + 50.0) / plot_px.0;
    let h = (series.len() as f64 * 19.0 + 14.0) / plot_px.1;
    (w.min(1.0), h.min(1.0))
}

/// A corner of the plotting area where a legend of relative size `legend` covers no data: each
/// series' polyline is sampled densely in relative coordinates (`rel` maps data to `[0, 1]^2`, y up).
fn free_corner(
    series: &[Series],
    legend: (f64, f64),
    rel: impl Fn((f64, f64)) -> (f64, f64),
) -> Option<SeriesLabelPosition> {
    let (w, h) = (legend.0 + 0.03, legend.1 + 0.03);
    let corners = [
        (SeriesLabelPosition::UpperRight, 1.0 - w, 1.0 - h),
        (SeriesLabelPosition::UpperLeft, 0.0, 1.0 - h),
        (SeriesLabelPosition::LowerRight, 1.0 - w, 0.0),
        (SeriesLabelPosition::LowerLeft, 0.0, 0.0),
    ];
    let inside =
        |(x, y): (f64, f64), cx: f64, cy: f64| x >= cx && x <= cx + w && y >= cy && y <= cy + h;
    corners.into_iter().find_map(|(pos, cx, cy)| {
        let hit = series.iter().any(|s| {
            let pts: Vec<(f64, f64)> = s.points.iter().map(|&p| rel(p)).collect();
            pts.iter().any(|&p| inside(p, cx, cy))
                || pts.windows(2).any(|seg| {
                    (1..50).any(|k| {
                        let t = k as f64 / 50.0;
                        let p = (
                            seg[0].0 + t * (seg[1].0 - seg[0].0),
                            seg[0].1 + t * (seg[1].1 - seg[0].1),
                        );
                        inside(p, cx, cy)
                    })
                })
        });
        (!hit).then_some(pos)
    })
}

/// A series for a line chart.
pub(crate) struct Series {
    pub(crate) name: String,
    pub(crate) points: Vec<(f64, f64)>,
    pub(crate) color: RGBColor,
    /// Per point, an interval `(low, high)` drawn as an error bar (empty: none).
    pub(crate) errors: Vec<(f64, f64)>,
}

fn line_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    xlabel: &str,
    ylabel: &str,
    series: &[Series],
    log_x: bool,
    log_y: bool,
) -> Res<()>
where
    DB::ErrorType: 'static,
{
    let bars = series.iter().flat_map(|s| {
        s.points
            .iter()
            .zip(&s.errors)
            .flat_map(|(p, e)| [(p.0, e.0), (p.0, e.1)])
    });
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .chain(bars);
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (1.0, 10.0, 1.0, 10.0);
    }
    let pad = |a: f64, b: f64, log: bool| {
        if log {
            (a / 1.5, b * 1.5)
        } else {
            let d = (b - a).abs().max(1e-9) * 0.08;
            (a - d, b + d)
        }
    };
    let (x0, x1) = pad(x0, x1, log_x);
    let (y0, mut y1) = pad(y0, y1, log_y);
    let (w, h) = area.dim_in_pixel();
    let plot_px = (
        w.saturating_sub(94).max(1) as f64,
        h.saturating_sub(99).max(1) as f64,
    );
    let legend = legend_box(series, plot_px);
    let to_rel = |x: f64, lo: f64, hi: f64, log: bool| {
        if log {
            (x.ln() - lo.ln()) / (hi.ln() - lo.ln())
        } else {
            (x - lo) / (hi - lo)
        }
    };
    let corner = free_corner(series, legend, |(x, y)| {
        (to_rel(x, x0, x1, log_x), to_rel(y, y0, y1, log_y))
    });
    let position = match corner {
        Some(c) => c,
        None => {
            // No empty corner: raise the top of the y axis so the data leave a band for the legend.
            let keep = (1.0 - legend.1 - 0.04).max(0.3);
            if log_y {
                y1 = (y0.ln() + (y1.ln() - y0.ln()) / keep).exp();
            } else {
                y1 = y0 + (y1 - y0) / keep;
            }
            SeriesLabelPosition::UpperRight
        }
    };
    // Iteration counts and other integer x data get integer tick labels only.
    let integer_x = !log_x
        && series
            .iter()
            .all(|s| s.points.iter().all(|p| p.0.fract() == 0.0));
    macro_rules! draw {
        ($xr:expr, $yr:expr) => {{
            let mut chart = ChartBuilder::on(area)
                .caption(title, ("sans-serif", 22))
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d($xr, $yr)?;
            chart
                .configure_mesh()
                .x_labels(6)
                .x_desc(xlabel)
                .y_desc(ylabel)
                .x_label_formatter(&|v| {
                    if log_x {
                        format!("{v:.1e}")
                    } else if integer_x && (v - v.round()).abs() > 1e-9 {
                        String::new()
                    } else if integer_x {
                        format!("{v:.0}")
                    } else {
                        format!("{v:.2}")
                    }
                })
                .y_label_formatter(&|v| {
                    if log_y {
                        format!("{v:.0e}")
                    } else {
                        format!("{v:.1}")
                    }
                })
                .label_style(("sans-serif", 14))
                .draw()?;
            for s in series {
                let c = s.color;
                chart
                    .draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(2)))?
                    .label(s.name.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                    });
                chart.draw_series(s.points.iter().map(|&p| Circle::new(p, 3, c.filled())))?;
                chart.draw_series(s.points.iter().zip(&s.errors).map(|(p, e)| {
                    PathElement::new(vec![(p.0, e.0), (p.0, e.1)], c.stroke_width(2))
                }))?;
            }
            chart
                .configure_series_labels()
                .position(position.clone())
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .draw()?;
        }};
    }
    match (log_x, log_y) {
        (true, true) => draw!((x0..x1).log_scale(), (y0..y1).log_scale()),
        (true, false) => draw!((x0..x1).log_scale(), y0..y1),
        (false, true) => draw!(x0..x1, (y0..y1).log_scale()),
        (false, false) => draw!(x0..x1, y0..y1),
    }
    Ok(())
}

/// Figure 4 analogue: percent reduction of RPE-L by PUDQ-RTR relative to SE-Sync vs sigma_w.
pub fn fig4(stats: &[CellStats], data_label: &str, out: &Path) -> Res<Vec<PathBuf>> {
    let mut series = Vec::new();
    let mut with_bars = false;
    for (k, d) in DATASETS.iter().enumerate() {
        // Reduction = minus PUDQ-RTR's percent change against SE-Sync; its CI is the negated one.
        let cells: Vec<&CellStats> = stats
            .iter()
            .filter(|c| c.data == data_label && c.dataset == *d && c.solver == "sesync")
            .filter(|c| c.pudq_change_pct_mean.is_some())
            .collect();
        let points: Vec<(f64, f64)> = cells
            .iter()
            .filter_map(|c| Some((c.sigma_w, -c.pudq_change_pct_mean?)))
            .collect();
        let errors: Vec<(f64, f64)> = cells
            .iter()
            .filter(|c| c.paired > 1)
            .filter_map(|c| Some((-c.pudq_change_pct_ci_hi?, -c.pudq_change_pct_ci_lo?)))
            .collect();
        let errors = if errors.len() == points.len() {
            errors
        } else {
            Vec::new()
        };
        with_bars |= !errors.is_empty();
        if !points.is_empty() {
            series.push(Series {
                name: d.to_string(),
                points,
                color: COLORS[k],
                errors,
            });
        }
    }
    let title = if with_bars {
        "RPE-L reduction of PUDQ-RTR relative to SE-Sync (mean, 95% CI)"
    } else {
        "RPE-L reduction of PUDQ-RTR relative to SE-Sync"
    };
    both!(&out.join("fig4_rpe_reduction"), (800, 520), |area| {
        line_chart(
            &area,
            title,
            "sigma_w",
            "reduction in RPE-L (%)",
            &series,
            true,
            false,
        )
    })
}

/// Reads a trace CSV as `(k, cost, grad_norm)`.
fn read_trace(path: &Path) -> Option<Vec<(f64, f64, f64)>> {
    let mut rdr = csv::Reader::from_path(path).ok()?;
    let mut v = Vec::new();
    for rec in rdr.records() {
        let rec = rec.ok()?;
        let k: f64 = rec.get(0)?.parse().ok()?;
        let c: f64 = rec.get(2)?.parse().ok()?;
        let g: f64 = rec.get(3)?.parse().ok()?;
        v.push((k, c, g));
    }
    Some(v)
}

/// Convergence figure: cost (relative to the final cost) and gradient norm per iteration, per solver.
pub fn convergence(
    out: &Path,
    dataset: &str,
    trial: usize,
    solvers: &[String],
) -> Res<Vec<PathBuf>> {
    let mut cost_series = Vec::new();
    let mut grad_series = Vec::new();
    for (k, s) in solvers.iter().enumerate() {
        let Some(tr) = read_trace(
            &out.join("traces")
                .join(format!("{dataset}_{trial}_{s}.csv")),
        ) else {
            continue;
        };
        let last = tr.last().map(|t| t.1).unwrap_or(1.0);
        let c = COLORS[k % COLORS.len()];
        cost_series.push(Series {
            name: s.clone(),
            points: tr.iter().map(|t| (t.0, (t.1 / last).max(1e-12))).collect(),
            color: c,
            errors: Vec::new(),
        });
        grad_series.push(Series {
            name: s.clone(),
            points: tr
                .iter()
                .filter(|t| t.2 > 0.0)
                .map(|t| (t.0, t.2))
                .collect(),
            color: c,
            errors: Vec::new(),
        });
    }
    let title = format!("{dataset}_{trial}");
    both!(&out.join("convergence"), (1200, 480), |area| {
        let (l, r) = area.split_horizontally(600);
        line_chart(
            &l,
            &format!("{title}: cost / final cost"),
            "iteration",
            "cost ratio",
            &cost_series,
            false,
            true,
        )
        .and_then(|_| {
            line_chart(
                &r,
                &format!("{title}: gradient norm"),
                "iteration",
                "||grad||",
                &grad_series,
                false,
                true,
            )
        })
    })
}

fn draw_graph<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    graph: &PoseGraph,
    poses: &[pudq::Pose2],
    truth: &[pudq::Pose2],
) -> Res<()>
where
    DB::ErrorType: 'static,
{
    let all = poses.iter().chain(truth);
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in all {
        x0 = x0.min(p.x);
        x1 = x1.max(p.x);
        y0 = y0.min(p.y);
        y1 = y1.max(p.y);
    }
    let pad = 0.03 * (x1 - x0).max(y1 - y0).max(1e-9);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .build_cartesian_2d(x0 - pad..x1 + pad, y0 - pad..y1 + pad)?;
    // Segments of the odometry (`loops = false`) or loop-closure edges between the given poses.
    let segments = |loops: bool, p: &'_ [pudq::Pose2], style: ShapeStyle| {
        graph
            .edges
            .iter()
            .filter(move |e| graph.is_loop_closure(e) == loops)
            .map(move |e| PathElement::new(vec![(p[e.i].x, p[e.i].y), (p[e.j].x, p[e.j].y)], style))
            .collect::<Vec<_>>()
    };
    chart.draw_series(segments(
        false,
        truth,
        RGBColor(170, 170, 170).stroke_width(3),
    ))?;
    chart.draw_series(segments(
        true,
        poses,
        RGBColor(214, 39, 40).mix(0.35).stroke_width(1),
    ))?;
    chart.draw_series(segments(
        false,
        poses,
        RGBColor(31, 119, 180).stroke_width(1),
    ))?;
    Ok(())
}

/// Figure 3 analogue: the noisy input (its odometry-composed vertices) and the PUDQ-RTR estimate;
/// odometry edges blue, loop closures red, ground truth gray. Both are rigidly aligned to the ground
/// truth (as for ATE).
pub fn fig3(
    graph: &PoseGraph,
    estimate: &PoseGraph,
    truth: &PoseGraph,
    name: &str,
    out: &Path,
) -> Res<Vec<PathBuf>> {
    let t = truth.poses();
    let align = |p: &[pudq::Pose2]| -> Vec<pudq::Pose2> {
        let g = posegraph::align_rigid(p, &t);
        p.iter().map(|q| g.compose(q)).collect()
    };
    let noisy = align(&graph.poses());
    let est = align(&estimate.poses());
    both!(&out.join("fig3_trajectory"), (1400, 700), |area| {
        let (l, r) = area.split_horizontally(700);
        draw_graph(
            &l,
            &format!("{name}: noisy input (odometry)"),
            graph,
            &noisy,
            &t,
        )
        .and_then(|_| draw_graph(&r, &format!("{name}: PUDQ-RTR estimate"), graph, &est, &t))
    })
}

/// A line chart of named series (colors in order), e.g. the Cayley studies' Figs. 2, 5, 6 and 9
/// analogues (fraction of trials vs sigma), their timing plot and the Fig. 8 example trajectory.
pub fn study_chart(
    out: &Path,
    stem: &str,
    labels: (&str, &str, &str),
    series: Vec<(String, Vec<(f64, f64)>)>,
    (log_x, log_y): (bool, bool),
) -> Res<Vec<PathBuf>> {
    let series: Vec<Series> = series
        .into_iter()
        .enumerate()
        .map(|(k, (name, points))| Series {
            name,
            points,
            color: COLORS[k % COLORS.len()],
            errors: Vec::new(),
        })
        .collect();
    let (title, xlabel, ylabel) = labels;
    both!(&out.join(stem), (800, 520), |area| {
        line_chart(&area, title, xlabel, ylabel, &series, log_x, log_y)
    })
}

/// `scaling.{svg,png}`: wall time and peak memory against the number of poses, log-log, one line per
/// solver (its fitted slope in the legend).
pub fn scaling_chart(
    out: &Path,
    time: Vec<(String, Vec<(f64, f64)>)>,
    memory: Vec<(String, Vec<(f64, f64)>)>,
) -> Res<Vec<PathBuf>> {
    let to_series = |v: Vec<(String, Vec<(f64, f64)>)>| -> Vec<Series> {
        v.into_iter()
            .enumerate()
            .filter(|(_, (_, p))| !p.is_empty())
            .map(|(k, (name, points))| Series {
                name,
                points,
                color: COLORS[k % COLORS.len()],
                errors: Vec::new(),
            })
            .collect()
    };
    let (t, m) = (to_series(time), to_series(memory));
    both!(&out.join("scaling"), (1300, 520), |area| {
        let (l, r) = area.split_horizontally(650);
        line_chart(
            &l,
            "Whole-process time",
            "poses N",
            "seconds",
            &t,
            true,
            true,
        )
        .and_then(|_| line_chart(&r, "Peak memory", "poses N", "MiB", &m, true, true))
    })
}
