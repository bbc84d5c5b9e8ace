"""``--storage-options``: the object store's endpoint and credentials from the command line only.

A local S3 server (moto, 127.0.0.1) with the AWS and fsspec configuration cleared from the
environment: the fleet's driver and workers reach it through the options alone, and the secret
appears in no output, report or manifest.
"""

from __future__ import annotations

import os
import urllib.request

import pytest

from harpnext.errors import InputError
from pipeline.storage_options import parse_storage_options
from tests.helpers.fleet import output_name, write_fleet
from tests.helpers.logs import make_weights
from tests.helpers.training import MICRO_PRESET

moto_server = pytest.importorskip("moto.moto_server.threaded_moto_server", reason="moto[server] is absent")
s3fs = pytest.importorskip("s3fs", reason="the s3 extra is not installed")

SECRET = "s3cr3t-Zq81-never-shown"


@pytest.fixture
def bare_s3(tmp_path, monkeypatch):
    """(endpoint, filesystem) of a fresh moto server; no AWS/fsspec setting left in the environment."""
    import fsspec

    for name in list(os.environ):
        if name.startswith(("AWS_", "FSSPEC_")):
            monkeypatch.delenv(name)
    monkeypatch.setenv("AWS_CONFIG_FILE", str(tmp_path / "no-aws-config"))  # no profile either
    monkeypatch.setenv("AWS_SHARED_CREDENTIALS_FILE", str(tmp_path / "no-aws-credentials"))
    monkeypatch.setenv("NO_PROXY", "127.0.0.1")
    monkeypatch.delitem(fsspec.config.conf, "s3", raising=False)
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    endpoint = f"http://{host}:{port}"
    urllib.request.urlopen(urllib.request.Request(f"{endpoint}/moto-api/reset", method="POST"), timeout=10)
    s3fs.S3FileSystem.clear_instance_cache()
    fs = s3fs.S3FileSystem(key="test-id", secret=SECRET, client_kwargs={"endpoint_url": endpoint})
    fs.mkdir("drives")
    fs.mkdir("labels")
    yield endpoint, fs
    s3fs.S3FileSystem.clear_instance_cache()
    server.stop()


def test_entries_nest_and_parse_as_json_when_they_parse():
    got = parse_storage_options(
        ["key=ID", "client_kwargs.endpoint_url=http://127.0.0.1:5000", "anon=false", 'config_kwargs={"a": 1}']
    )
    assert got == {
        "key": "ID",
        "client_kwargs": {"endpoint_url": "http://127.0.0.1:5000"},
        "anon": False,
        "config_kwargs": {"a": 1},
    }
    assert parse_storage_options([]) is None and parse_storage_options(None) is None


@pytest.mark.parametrize(
    ("entries", "message"),
    [
        ([SECRET], "entry 1: expected KEY=VALUE"),
        (["key=a", f"=={SECRET}"], "entry 2: expected KEY=VALUE"),
        ([f"secret={{{SECRET}"], "secret: the value is not valid JSON"),
        (["a=1", "a.b=2"], "a: given both as a value and as a group"),
        (["a=1", "a=2"], "a: given twice"),
    ],
)
def test_bad_entries_are_one_line_errors_that_never_quote_a_value(entries, message):
    with pytest.raises(InputError) as caught:
        parse_storage_options(entries)
    assert message in str(caught.value) and SECRET not in str(caught.value)


def test_a_fleet_reaches_the_store_through_its_storage_options_only(tmp_path, bare_s3, capfd):
    from pipeline.cli import main

    endpoint, fs = bare_s3
    weights = make_weights(tmp_path / "random.safetensors", MICRO_PRESET)
    logs = write_fleet(tmp_path / "in")
    mcaps = {rel: n for rel, n in logs.items() if rel.endswith(".mcap")}
    for rel in mcaps:  # MCAPs (read in place) and one bag (copied to a local folder first)
        fs.put_file(str(tmp_path / "in" / rel), f"drives/fleet/{rel}")
    fs.put_file(str(tmp_path / "in" / "old0.bag"), "drives/fleet/old0.bag")
    args = ["fleet", "s3://drives/fleet/", "-o", "s3://labels/run", "-w", str(weights)]
    args += ["--device", "cpu", "--workers", "1", "--cpus-per-worker", "1", "--retries", "0"]
    for entry in ("key=test-id", f"secret={SECRET}", f"client_kwargs.endpoint_url={endpoint}"):
        args += ["--storage-options", entry]
    args += ["--storage-options", "client_kwargs.region_name=us-east-1"]
    assert main(args) == 0
    out, err = capfd.readouterr()
    assert "2 labelled" in err and SECRET not in out + err

    fs.invalidate_cache()
    keys = sorted(k[len("labels/run/") :] for k in fs.find("labels/run"))
    expected = [output_name(rel, "mcap") for rel in [*mcaps, "old0.bag"]]
    assert keys == sorted(["_harpnext/manifest.parquet", "_harpnext/report.json", *expected])
    for key in ("_harpnext/manifest.parquet", "_harpnext/report.json"):
        assert SECRET.encode() not in fs.cat_file(f"labels/run/{key}")
    assert endpoint.encode() not in fs.cat_file("labels/run/_harpnext/report.json")

    # without the options the store has no credentials: the run fails, saying so in one line
    assert main([*args[: args.index("--storage-options")], "--force", "-q"]) == 1  # bad input, not a bug
    out, err = capfd.readouterr()
    assert err.count("\n") == 1 and err.startswith("error: object store: no credentials")
    assert SECRET not in out + err


def test_a_bad_storage_option_is_a_one_line_error(tmp_path, capfd):
    from pipeline.cli import main  # PROBE

    weights = make_weights(tmp_path / "random.safetensors", MICRO_PRESET)
    (tmp_path / "in").mkdir()
    for bad in (SECRET, f"secret=[{SECRET}"):
        args = ["fleet", str(tmp_path / "in"), "-o", str(tmp_path / "out"), "-w", str(weights)]
        assert main([*args, "--storage-options", bad]) == 1
        _, err = capfd.readouterr()
        assert err.count("\n") == 1 and err.startswith("error: --storage-options") and SECRET not in err
        assert not (tmp_path / "out").exists()
        args = ["label", str(tmp_path / "in" / "x.mcap"), "-o", str(tmp_path / "x.out.mcap")]
        assert main([*args, "--storage-options", bad]) == 1
        _, err = capfd.readouterr()
        assert err.count("\n") == 1 and err.startswith("error: --storage-options") and SECRET not in err


def test_the_options_stay_out_of_the_template_repr():
    from pipeline.label import LabelOptions

    opts = LabelOptions(input="-", output="-", storage_options={"secret": SECRET})
    assert SECRET not in repr(opts)


def test_label_reads_and_writes_s3_through_its_storage_options_only(tmp_path, bare_s3, capfd):
    from pipeline.cli import main
    from tests.helpers.fleet import POINTS, check_output
    from tests.helpers.logs import make_cloud, write_ros2_mcap

    endpoint, fs = bare_s3
    weights = make_weights(tmp_path / "random.safetensors", MICRO_PRESET)
    write_ros2_mcap(tmp_path / "drive0.mcap", {"/points": [make_cloud("plain", POINTS, seed=0)]})
    fs.put_file(str(tmp_path / "drive0.mcap"), "drives/drive0.mcap")
    args = ["label", "s3://drives/drive0.mcap", "-o", "s3://labels/drive0.mcap", "-w", str(weights)]
    args += ["--device", "cpu", "--storage-options", "key=test-id"]
    args += [
        "--storage-options",
        f"secret={SECRET}",
        "--storage-options",
        f"client_kwargs.endpoint_url={endpoint}",
    ]
    assert main(args) == 0
    out, err = capfd.readouterr()
    assert SECRET not in out + err
    fs.invalidate_cache()
    fs.get_file("labels/drive0.mcap", str(tmp_path / "check.mcap"))
    check_output(tmp_path / "check.mcap", 1)
    assert SECRET.encode() not in (tmp_path / "check.mcap").read_bytes()  # not in the harpnext metadata
