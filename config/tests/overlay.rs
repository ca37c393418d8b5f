//! `extends` overlays on real files: values merged table by table, errors that name the file.

use keyest_config::{read_toml, ConfigError};
use serde::Deserialize;
use std::path::PathBuf;

#[derive(Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
struct Inner {
    a: u32,
    b: u32,
}

#[derive(Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
struct Outer {
    name: String,
    inner: Inner,
}

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("keyest-config-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("sub")).expect("dir");
    d
}

#[test]
fn a_file_takes_its_base_and_overrides_key_by_key() {
    let d = dir("merge");
    std::fs::write(
        d.join("base.toml"),
        "name = \"base\"\n[inner]\na = 1\nb = 2\n",
    )
    .expect("w");
    std::fs::write(
        d.join("sub/over.toml"),
        "extends = \"../base.toml\"\n[inner]\nb = 5\n",
    )
    .expect("w");
    let c: Outer = read_toml(&d.join("sub/over.toml")).expect("reads");
    assert_eq!(
        c,
        Outer {
            name: "base".into(),
            inner: Inner { a: 1, b: 5 }
        }
    );
}

#[test]
fn cycles_missing_bases_and_unknown_keys_are_refused_by_name() {
    let d = dir("bad");
    std::fs::write(d.join("a.toml"), "extends = \"b.toml\"\n").expect("w");
    std::fs::write(d.join("b.toml"), "extends = \"a.toml\"\n").expect("w");
    let e = read_toml::<Outer>(&d.join("a.toml")).unwrap_err();
    assert!(
        matches!(e, ConfigError::Parse { .. }) && e.to_string().contains("cycle"),
        "{e}"
    );
    std::fs::write(d.join("c.toml"), "extends = \"missing.toml\"\n").expect("w");
    let e = read_toml::<Outer>(&d.join("c.toml")).unwrap_err();
    assert!(e.to_string().contains("missing.toml"), "{e}");
    std::fs::write(d.join("d.toml"), "[inner]\nc = 1\n").expect("w");
    let e = read_toml::<Outer>(&d.join("d.toml")).unwrap_err();
    assert!(
        e.to_string().contains("d.toml") && e.to_string().contains('c'),
        "{e}"
    );
    std::fs::write(d.join("e.toml"), "extends = 3\n").expect("w");
    let e = read_toml::<Outer>(&d.join("e.toml")).unwrap_err();
    assert!(e.to_string().contains("extends"), "{e}");
}
