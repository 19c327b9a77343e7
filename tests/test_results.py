"""The machine line at the top of every results file names the CPU model (figures move with it)."""

from april.results import cpu_model, machine


def test_cpu_model_reads_the_model_name(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 7B13\nflags\t: fpu\n")
    assert cpu_model(str(info)) == "AMD EPYC 7B13"


def test_cpu_model_without_cpuinfo_falls_back(tmp_path):
    got = cpu_model(str(tmp_path / "missing"))
    assert got and "model name" not in got


def test_machine_line_holds_the_cpu_model():
    line = machine()
    assert f", {cpu_model()}, " in line
    assert " cores" in line
