from nwm_core.cli import main


def test_bench_velocity_prints_one_row_per_mixer_and_history(capsys):
    argv = ["bench", "velocity", "--preset", "tiny", "--latent-channels", "8", "--candidates", "2",
            "--history", "2", "3", "--repeats", "1", "--mixers", "global_softmax", "cached_linear"]
    assert main(argv) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[2:]]
    assert [(r[0], r[1]) for r in rows] == [("global_softmax", "2"), ("global_softmax", "3"),
                                            ("cached_linear", "2"), ("cached_linear", "3")]
    assert all(r[5].endswith("x") for r in rows)
