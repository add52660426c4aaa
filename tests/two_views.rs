//! What two views cannot tell (issue 21, item 4; `src/fit/freeform/trade.rs`). The curled
//! 95 mm tensile bar, fitted with `curling,freeform` from warpfit's own simulated scans
//! (seeded; the seed is in every failure message):
//! - the S-bend of `tests/freeform.rs` seen in two table views (upright and upside down,
//!   posed freely): the net's traded directions are marked, the net holds a field in them,
//!   the curl's parameters that trade with them are `null` with the reason (the views named,
//!   a linking scan advised), and `compensate` refuses the fit file unless the net is dropped;
//! - the pure curl in the same two views: the trade is marked (it is the coverage's), the net
//!   holds nothing in it, no parameter is `null`, and the compensation closes the loop;
//! - the S-bend scanned all round (one view, every face): no trade, and the compensation
//!   closes the loop;
//! - two views of which one is all round: the skins are linked within that view, no trade.

mod common;

use std::path::PathBuf;

use common::planted::*;
use warpfit::fit::fitting::Fit;
use warpfit::geometry::mesh::TriMesh;
use warpfit::geometry::{Point3, Vector3};
use warpfit::model::fitfile::FitFile;
use warpfit::model::recipe::Recipe;
use warpfit::produce::compensation::{plan, CompensationError, PlanOptions};

fn bar() -> TriMesh {
    warpfit::model::parts::reference_part("tensile-bar").unwrap()
}

fn truth(cad: &TriMesh, extra: fn(&Point3) -> Vector3) -> Planted {
    Planted {
        recipe: curl(cad),
        extra,
    }
}

fn file(fit: &Fit) -> FitFile {
    warpfit::fit::report::fit_file(fit, "tensile-bar", Default::default())
}

/// What the fit says, for failure messages.
fn describe(name: &str, seed: u64, fit: &Fit) -> String {
    let fe = &fit.effects[0];
    let trade = fit.check.freeform.as_ref().and_then(|n| n.trade.as_ref());
    format!(
        "{name} (seed {seed}): curl {:?}, nulls {:?}; trade {}",
        fe.instance.params(),
        fe.null_reason,
        trade.map_or("none".to_string(), |t| format!(
            "{} directions below {}, smallest shares {:?}, net {:.4} mm RMS in them ({:?}), linking {:?}, holds {}: {}",
            t.traded,
            warpfit::fit::freeform::trade::TRADE_SHARE,
            t.shares,
            t.net_rms_mm,
            t.net_by_face_mm,
            t.linking,
            t.holds,
            t.sentence
        ))
    )
}

/// The all-round cloud of the S-bent bar: an upright and an upside-down scan merged in the
/// first's scanner frame (their true relative pose).
fn all_round(cad: &TriMesh, t: &Planted, seed: u64) -> Vec<Point3> {
    let (mut pts, to_cad) = table_scan(cad, t, table(35.0, false), seed);
    let (second, second_to_cad) = table_scan(cad, t, table(35.0, true), seed + 1);
    let into_first = to_cad.inverse() * second_to_cad;
    pts.extend(second.iter().map(|p| into_first * p));
    pts
}

/// Measured (seed 1302): 2 directions below the threshold (smallest share 0.012, on −Z and
/// +Z), the net holds 0.029 mm RMS in them; h2 (0.2107 for 0.2) trades with them and is
/// null; the top or the bottom seen by both views would remove the trade.
#[test]
fn s_bend_in_two_views_is_marked_and_not_compensated_with_its_net() {
    let seed = 1302;
    let cad = bar();
    let t = truth(&cad, s_bend);
    let fit = fit_planted(&cad, &t, seed);
    let what = describe("s-bend, two table views", seed, &fit);
    eprintln!("{what}");
    let trade = fit.check.freeform.as_ref().unwrap().trade.as_ref();
    let trade = trade.expect(&what);
    assert!(trade.traded > 0 && trade.holds, "{what}");
    assert!(trade.net_rms_mm > 0.01, "{what}");
    let h2 = fit.effects[0].null_reason[2].as_deref().expect(&what);
    for part in [
        "curling.h2 is not determined by the scan",
        "the 2 views (seed1302.view0, seed1302.view1) are posed freely",
        "one view that sees the top and the bottom together (all round)",
        "falls from",
    ] {
        assert!(h2.contains(part), "{part}: {what}");
    }
    // the fit file: h2 null, the mark undetermined; compensate refuses it with its net
    let f = file(&fit);
    assert_eq!(f.effects[0].params.get("h2"), Some(&None), "{what}");
    let mark = &f.extra["freeform"]["views_trade"];
    assert_eq!(mark["determined"], serde_json::json!(false), "{what}");
    assert_eq!(mark["traded"], serde_json::json!(trade.traded), "{what}");
    let fits = [(PathBuf::from("s-bend.json"), f)];
    match plan(&fits, &PlanOptions::default()) {
        Err(CompensationError::ViewsTrade { reason, .. }) => {
            assert!(reason.contains("posed freely"), "{reason}")
        }
        other => panic!("{what}: compensate did not refuse: {:?}", other.map(|_| ())),
    }
    let dropped = PlanOptions {
        drop: vec!["freeform".into()],
        ..PlanOptions::default()
    };
    let p = plan(&fits, &dropped).expect(&what);
    assert!(
        p.uncompensated
            .iter()
            .any(|u| u.param.as_deref() == Some("h2")),
        "{what}"
    );
    // the picture (GUIDE.md's, docs/two-views.s-bend.png): the net's traded part turns the
    // top skin against the bottom one — where it is, the two skins move apart
    let net = fit.check.freeform.as_ref().unwrap();
    let png = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("s-bend.views_trade.png");
    let title = "seed1302.view0, seed1302.view1: what the views cannot tell";
    warpfit::plot::trade::write_trade_plot(net, trade, title, &png).expect(&what);
    let bytes = std::fs::read(&png).expect(&what);
    assert!(
        bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000,
        "{what}"
    );
    eprintln!("wrote {}", png.display());
}

/// Measured (seed 1304): 2 directions below the threshold (shares 0.0144, 0.0159, the next
/// 0.127), the net holds under 10⁻⁵ mm RMS in them: nothing is null, d 25.007, h1
/// 0.29992, h2 0.19998; compensated to 0.1 % RMS and max of the uncompensated print.
#[test]
fn pure_curl_in_two_views_is_marked_but_determined() {
    let seed = 1304;
    let cad = bar();
    let t = truth(&cad, none);
    let fit = fit_planted(&cad, &t, seed);
    let what = describe("pure curl, two table views", seed, &fit);
    eprintln!("{what}");
    let trade = fit.check.freeform.as_ref().unwrap().trade.as_ref();
    let trade = trade.expect(&what);
    assert!(trade.traded > 0 && !trade.holds, "{what}");
    assert!(trade.net_rms_mm < 0.001, "{what}");
    assert!(
        fit.effects[0].null_reason.iter().all(|r| r.is_none()),
        "{what}"
    );
    let f = file(&fit);
    assert_eq!(
        f.extra["freeform"]["views_trade"]["determined"],
        serde_json::json!(true),
        "{what}"
    );
    let fits = [(PathBuf::from("curl.json"), f.clone())];
    assert!(plan(&fits, &PlanOptions::default()).is_ok(), "{what}");
    let cl = closed_loop(&cad, &t, &Recipe::from_fit_known(&f).unwrap().0);
    assert!(
        cl.rms1 <= 0.05 * cl.rms0 && cl.max1 <= 0.10 * cl.max0,
        "{what}\n{}",
        cl.report
    );
}

/// Measured (seed 1302): no trade (one view); compensated to 0.8 % RMS, 1.2 % max.
#[test]
fn s_bend_scanned_all_round_is_not_marked_and_compensates() {
    let seed = 1302;
    let cad = bar();
    let t = truth(&cad, s_bend);
    let fit = fit_clouds(&cad, vec![("all-round".into(), all_round(&cad, &t, seed))]);
    let what = describe("s-bend, all round", seed, &fit);
    eprintln!("{what}");
    assert!(
        fit.check.freeform.as_ref().unwrap().trade.is_none(),
        "{what}"
    );
    assert!(
        fit.effects[0].null_reason.iter().all(|r| r.is_none()),
        "{what}"
    );
    let f = file(&fit);
    assert!(f.extra["freeform"].get("views_trade").is_none(), "{what}");
    let cl = closed_loop(&cad, &t, &Recipe::from_fit_known(&f).unwrap().0);
    eprintln!("{}", cl.report);
    assert!(
        cl.rms1 <= 0.05 * cl.rms0 && cl.max1 <= 0.10 * cl.max0,
        "{what}\n{}",
        cl.report
    );
}

/// Two views, one of them all round: that view links the skins, and no direction of the
/// net trades with the views' relative pose.
#[test]
fn two_views_that_link_the_skins_are_not_marked() {
    let seed = 1306;
    let cad = bar();
    let t = truth(&cad, s_bend);
    let upright = table_scan(&cad, &t, table(-20.0, false), seed + 7).0;
    let fit = fit_clouds(
        &cad,
        vec![
            ("all-round".into(), all_round(&cad, &t, seed)),
            ("upright".into(), upright),
        ],
    );
    let what = describe("s-bend, all round and upright", seed, &fit);
    eprintln!("{what}");
    let trade = fit.check.freeform.as_ref().unwrap().trade.as_ref();
    let trade = trade.expect(&what);
    assert_eq!(trade.traded, 0, "{what}");
    assert!(
        fit.effects[0].null_reason.iter().all(|r| r.is_none()),
        "{what}"
    );
}
