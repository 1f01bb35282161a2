//! `gazegate study ANSWERS.csv`: the paper's questionnaire statistics (SPEC section 7).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Subcommand, ValueEnum};
use gazegate_study::{
    Alternative, Answers, Continuity, PMethod, Scale, Style, WilcoxonConfig, ZeroMethod, analyze,
    plot_means, render,
};

/// Arguments of `gazegate study`: either a subcommand or the arguments of `analyze`.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct StudyArgs {
    #[command(subcommand)]
    command: Option<StudyCommand>,
    #[command(flatten)]
    analyze: AnalyzeArgs,
}

/// Study subcommands.
#[derive(Debug, Subcommand)]
enum StudyCommand {
    /// Analyse an answers file (what `gazegate study ANSWERS.csv` does).
    Analyze(AnalyzeArgs),
    /// Write a generated answers file shaped like the paper's study: 15 subjects, EC1-EC3,
    /// Q1 in all conditions, Q2-Q13 in EC2 and EC3, 4-point Likert scores.
    Example(ExampleArgs),
}

/// Arguments of `gazegate study [analyze] ANSWERS.csv`.
#[derive(Debug, clap::Args)]
struct AnalyzeArgs {
    /// Answers CSV, long (`subject,condition,item,score`) or wide (`subject,condition,Q1,Q2,...`,
    /// one row per subject and condition); the layout is detected from the header.
    #[arg(value_name = "ANSWERS.csv", required = true)]
    answers: Option<PathBuf>,
    /// Lowest score of the answer scale.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    scale_min: f64,
    /// Highest score of the answer scale (the paper's 4-point Likert scale: 1..4).
    #[arg(long, default_value_t = 4.0, allow_negative_numbers = true)]
    scale_max: f64,
    /// How Wilcoxon tests treat zero differences.
    #[arg(long, value_enum, default_value_t = ZeroArg::Wilcox)]
    zero_method: ZeroArg,
    /// How Wilcoxon p-values are computed.
    #[arg(long, value_enum, default_value_t = MethodArg::Auto)]
    method: MethodArg,
    /// Alternative hypothesis about d = second - first.
    #[arg(long, value_enum, default_value_t = AlternativeArg::TwoSided)]
    alternative: AlternativeArg,
    /// Continuity correction for the normal approximation.
    #[arg(long)]
    correction: bool,
    /// Print Markdown tables instead of plain text.
    #[arg(long)]
    markdown: bool,
    /// Also write the full report as JSON to FILE.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Also draw the means ± SD bar plot to FILE.png.
    #[arg(long, value_name = "FILE.png")]
    plot: Option<PathBuf>,
}

/// Arguments of `gazegate study example`.
#[derive(Debug, clap::Args)]
struct ExampleArgs {
    /// Where to write the answers CSV (long layout).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Seed of the generator; the same seed writes the same file.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Replace FILE if it exists.
    #[arg(long)]
    force: bool,
}

/// SciPy's `zero_method`.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum ZeroArg {
    /// Drop zero differences.
    Wilcox,
    /// Rank zeros, then drop their ranks.
    Pratt,
    /// Rank zeros and split their ranks between R+ and R-.
    Zsplit,
}

/// SciPy's `method`.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum MethodArg {
    /// SciPy >= 1.15's rule: exact without ties/zeros, permutation up to 13 pairs, else normal.
    Auto,
    /// Exact null distribution of untied ranks.
    Exact,
    /// Normal approximation with tie correction.
    #[value(alias = "asymptotic")]
    Approx,
    /// Exact distribution over all sign flips of the observed differences.
    Permutation,
}

/// SciPy's `alternative`.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum AlternativeArg {
    /// Two-sided.
    TwoSided,
    /// The second condition scores lower.
    Less,
    /// The second condition scores higher.
    Greater,
}

/// Run `gazegate study`.
pub fn run(args: StudyArgs) -> anyhow::Result<ExitCode> {
    match args.command {
        Some(StudyCommand::Analyze(analyze)) => run_analyze(analyze),
        Some(StudyCommand::Example(example)) => run_example(example),
        None => run_analyze(args.analyze),
    }
}

fn run_analyze(args: AnalyzeArgs) -> anyhow::Result<ExitCode> {
    let path = args.answers.context("no answers file given")?;
    let scale = Scale::new(args.scale_min, args.scale_max)?;
    let config = WilcoxonConfig {
        zero_method: match args.zero_method {
            ZeroArg::Wilcox => ZeroMethod::Wilcox,
            ZeroArg::Pratt => ZeroMethod::Pratt,
            ZeroArg::Zsplit => ZeroMethod::Zsplit,
        },
        method: match args.method {
            MethodArg::Auto => PMethod::Auto,
            MethodArg::Exact => PMethod::Exact,
            MethodArg::Approx => PMethod::Approx,
            MethodArg::Permutation => PMethod::Permutation,
        },
        alternative: match args.alternative {
            AlternativeArg::TwoSided => Alternative::TwoSided,
            AlternativeArg::Less => Alternative::Less,
            AlternativeArg::Greater => Alternative::Greater,
        },
        continuity: if args.correction {
            Continuity::Corrected
        } else {
            Continuity::Uncorrected
        },
    };
    let answers = Answers::read(&path, scale)?;
    let report = analyze(&answers, &config)?;
    if let Some(json) = &args.json {
        report.write_json(json)?;
        eprintln!("wrote {}", json.display());
    }
    if let Some(plot) = &args.plot {
        plot_means(&report, plot)?;
        eprintln!("wrote {}", plot.display());
    }
    let style = if args.markdown {
        Style::Markdown
    } else {
        Style::Text
    };
    use std::io::Write;
    std::io::stdout().write_all(render(&report, style).as_bytes())?;
    Ok(ExitCode::SUCCESS)
}

fn run_example(args: ExampleArgs) -> anyhow::Result<ExitCode> {
    if args.out.exists() && !args.force {
        bail!("{} exists; pass --force to replace it", args.out.display());
    }
    gazegate_study::write_example(&args.out, args.seed)?;
    eprintln!("wrote {} (seed {})", args.out.display(), args.seed);
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use crate::{Cli, Command};

    fn parse(args: &[&str]) -> StudyArgs {
        match Cli::try_parse_from(args).unwrap().command {
            Command::Study(study) => study,
            other => panic!("parsed {other:?}"),
        }
    }

    #[test]
    fn the_answers_file_may_follow_study_directly_or_analyze() {
        let direct = parse(&[
            "gazegate",
            "study",
            "answers.csv",
            "--zero-method",
            "pratt",
            "--correction",
        ]);
        assert!(direct.command.is_none());
        assert_eq!(
            direct.analyze.answers.as_deref(),
            Some(std::path::Path::new("answers.csv"))
        );
        assert!(matches!(direct.analyze.zero_method, ZeroArg::Pratt) && direct.analyze.correction);
        let explicit = parse(&[
            "gazegate",
            "study",
            "analyze",
            "answers.csv",
            "--method",
            "asymptotic",
        ]);
        let Some(StudyCommand::Analyze(args)) = explicit.command else {
            panic!("analyze")
        };
        assert!(matches!(args.method, MethodArg::Approx));
        let example = parse(&[
            "gazegate", "study", "example", "--out", "a.csv", "--seed", "9",
        ]);
        assert!(matches!(
            example.command,
            Some(StudyCommand::Example(ExampleArgs { seed: 9, .. }))
        ));
        assert!(
            Cli::try_parse_from(["gazegate", "study"]).is_err(),
            "an answers file is required"
        );
    }

    #[test]
    fn an_example_analyses_to_json_plot_and_refuses_to_overwrite() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("answers.csv");
        let (json, png) = (dir.path().join("r.json"), dir.path().join("means.png"));
        let p = |path: &std::path::Path| path.to_str().unwrap().to_string();
        run(parse(&["gazegate", "study", "example", "--out", &p(&csv)])).unwrap();
        let err = run(parse(&[
            "gazegate",
            "study",
            "example",
            "--out",
            &p(&csv),
            "--seed",
            "2",
        ]))
        .unwrap_err();
        assert!(err.to_string().contains("exists; pass --force"), "{err}");
        run(parse(&[
            "gazegate",
            "study",
            &p(&csv),
            "--json",
            &p(&json),
            "--plot",
            &p(&png),
        ]))
        .unwrap();
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(report["wilcoxon"].as_array().unwrap().len(), 12, "Q2-Q13");
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    }
}
