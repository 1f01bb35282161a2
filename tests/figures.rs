//! Figures a person reads: each threshold of the stooping figure in its own colour, dashed in
//! the plot and in its legend.

use gazegate_controller::{
    Condition, SimSetup, THETA_BEND_COLOUR, THETA_STAND_COLOUR, simulate, write_outputs,
};

#[test]
fn the_stooping_figure_tells_theta_stand_from_theta_bend() {
    let setup = SimSetup::default();
    let runs = [
        simulate(&setup, Condition::Ec2).unwrap(),
        simulate(&setup, Condition::Ec3).unwrap(),
    ];
    let dir = tempfile::tempdir().unwrap();
    write_outputs(dir.path(), &runs).unwrap();
    let png = image::open(dir.path().join("stooping.png"))
        .unwrap()
        .to_rgb8();
    for (name, colour) in [
        ("theta_stand", THETA_STAND_COLOUR),
        ("theta_bend", THETA_BEND_COLOUR),
    ] {
        let px: Vec<(u32, u32)> = png
            .enumerate_pixels()
            .filter(|(_, _, p)| p.0 == [colour.0, colour.1, colour.2])
            .map(|(x, y, _)| (x, y))
            .collect();
        // A dashed line across the top panel, two pixels thick: most of its columns inked,
        // with gaps.
        let mut columns: Vec<u32> = px.iter().map(|p| p.0).collect();
        columns.sort_unstable();
        columns.dedup();
        assert!(
            columns.len() > 500 && columns.len() < 1000,
            "{name}: {} columns in its colour (dashed across ~1100 px)",
            columns.len()
        );
        assert!(
            px.iter().all(|p| p.1 < 1300 / 4),
            "{name}: only in the first panel"
        );
    }
}
