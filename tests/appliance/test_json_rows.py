"""The recording reader's own JSON number parser: exact against Python's float(), and the
reader gives the same arrays on its fast path as on the general one."""

import struct
from decimal import Decimal, getcontext

import numpy as np
import orjson
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import appliance.recording.json_rows as jr
from appliance.core.channels import SENSOR_DTYPE
from appliance.core.errors import RecordingError
from appliance.recording import json_mcap as recording
from appliance.recording.files import load, open_recording
from appliance.recording.json_mcap import Recording, write_recording
from appliance.recording.simulation import simulated_recording
from drivers.twin.source import TwinSettings


def parse(text: str):
    """(value, parsed) of one JSON number by the kernel; parsed False = left to the
    fallback. The whole text must be consumed."""
    b = np.frombuffer(text.encode(), np.uint8)
    _, value, end, ok = jr._number(b, 0, len(b), jr.POW5, False)
    return value, ok and end == len(b)


def same_bits(a: float, b: float) -> bool:
    return struct.pack("<d", a) == struct.pack("<d", b)


def test_power_of_five_table_known_entries():
    # 5**-342 and 5**0, normalised: the first words of the published Eisel-Lemire table
    assert int(jr.POW5[0]) == 0xEEF453D6923BD65A and int(jr.POW5[1]) == 0x113FAA2906A13B3F
    assert int(jr.POW5[2 * 342]) == 1 << 63 and int(jr.POW5[2 * 342 + 1]) == 0


def test_random_doubles_in_every_form_are_exact():
    rng = np.random.default_rng(3)
    bits = rng.integers(0x0010000000000000, 0x7FEFFFFFFFFFFFFF, 20000, dtype=np.uint64)
    values = bits.view(np.float64) * np.where(rng.random(20000) < 0.5, -1.0, 1.0)
    texts = [f(float(x)) for x in values
             for f in (repr, "{:.17g}".format, "{:.19g}".format, "{:.15e}".format,
                       "{:.3g}".format)]
    texts += [repr(float(x)) for x in rng.normal(size=5000) * 1e-3]  # sensor-like values
    left = 0
    for t in texts:
        value, ok = parse(t)
        if ok:
            assert same_bits(value, float(t)), t
        else:
            left += 1
    assert left == 0  # none of these needs the fallback (19 digits or fewer, normal)


def test_halfway_cases_round_to_even():
    getcontext().prec = 80
    rng = np.random.default_rng(4)
    for x in rng.uniform(1.0, 2.0, 3000) * 2.0 ** rng.integers(-1000, 1000, 3000):
        up = np.nextafter(x, np.inf)
        mid = (Decimal(float(x)) + Decimal(float(up))) / 2
        for text in (format(mid, ".18e"), format(mid, ".40e")):
            value, ok = parse(text)
            if ok:  # 19 significant digits or fewer
                assert same_bits(value, float(text)), text
    for text in ("9007199254740993", "9007199254740995", "2.5e-1", "0.1", "1e23", "1e22",
                 "1.7976931348623157e308", "4.9406564584124654e-300"):
        value, ok = parse(text)
        assert ok and same_bits(value, float(text)), text


@pytest.mark.parametrize("text, expect", [
    ("0", 0.0), ("-0", -0.0), ("-0.0", -0.0), ("1E5", 1e5), ("1e-5", 1e-5), ("-1e-400", -0.0),
    ("2.2250738585072014e-308", 2.2250738585072014e-308),  # the smallest normal
])
def test_edge_values(text, expect):
    value, ok = parse(text)
    assert ok and same_bits(value, expect)


@pytest.mark.parametrize("text", ["1.5e-320", "5e-324", "1e400", "12345678901234567890",
                                  "00", "1.", "-", "0.1e", ".5", "+1", "1e+", "NaN"])
def test_what_the_kernel_leaves_to_the_general_parser(text):
    assert not parse(text)[1]  # subnormal, overflow, > 19 digits, or not JSON


@settings(max_examples=300, deadline=None)
@given(x=st.floats(allow_nan=False, allow_infinity=False))
def test_any_double_as_orjson_prints_it(x):
    text = orjson.dumps(x).decode()
    value, ok = parse(text)
    if ok:
        assert same_bits(value, x), text
    else:
        assert x != 0 and abs(x) < 2.2250738585072014e-308  # only subnormals fall back


def rows_text(rows: np.ndarray) -> bytes:
    return b",".join(orjson.dumps(dict(zip(rows.dtype.names, r, strict=True)))
                     for r in zip(*[rows[n].tolist() for n in rows.dtype.names], strict=True))


def test_rows_equal_the_json_parser(params):
    rec = simulated_recording(TwinSettings(duration_s=0.3, seed=2, dropout=0.2), params)
    for rows in (rec.sensors, rec.truth):
        text = rows_text(rows)
        back = jr.read_rows([(len(rows), text)], rows.dtype)
        assert back is not None and back.tobytes() == rows.tobytes()  # NaN (null) included
        split = text.index(b"},{", len(text) // 2) + 1  # two runs, cut between objects
        n1 = text[:split].count(b"{")
        again = jr.read_rows([(n1, text[:split]), (len(rows) - n1, text[split + 1:])],
                             rows.dtype)
        assert again.tobytes() == rows.tobytes()


@pytest.mark.parametrize("text", [
    b'{"t_ns":1,"seq":2,"s1":1.0}',  # fields missing
    b'{"t_ns": 1}',  # a space
    b'{"seq":1,"t_ns":2}',  # another order
    b'{"t_ns":"1"}',  # a string
    b'{"t_ns":1.5}',  # an integer field with a fraction
])
def test_other_forms_are_left_to_the_general_parser(text):
    assert jr.read_rows([(1, text)], SENSOR_DTYPE) is None


def test_the_fast_decoder_and_mcaps_reader_agree(tmp_path, params):
    """The same file through the fast decoder and through mcap's own reader with the JSON
    decoder: the same arrays, bit for bit, and the same metadata."""
    rec = simulated_recording(TwinSettings(duration_s=5.0, seed=8, dropout=0.05), params)
    f = tmp_path / "r.mcap"
    write_recording(f, rec)
    fast, general = open_recording(f, "fast"), open_recording(f, "mcap")
    assert (fast.decoder, general.decoder, open_recording(f).decoder) == ("fast", "mcap", "fast")
    for r in (fast.samples(), general.samples()):
        assert r.sensors.tobytes() == rec.sensors.tobytes()
        assert r.truth.tobytes() == rec.truth.tobytes()
        assert r.metadata == fast.samples().metadata


def test_a_file_in_another_form_is_read_the_general_way(tmp_path, params):
    """Messages written with spaces and keys in another order (another tool's writer)."""
    rec = simulated_recording(TwinSettings(duration_s=0.2, seed=1), params)
    f = tmp_path / "r.mcap"
    original = recording._encode
    try:
        recording._encode = lambda rows: [
            orjson.dumps(dict(reversed(list(orjson.loads(m).items()))))
            .replace(b",", b", ") for m in original(rows)]
        write_recording(f, rec)
    finally:
        recording._encode = original
    opened = open_recording(f)
    assert opened.decoder == "mcap"
    with pytest.raises(RecordingError, match="not in the form of the fast decoder"):
        open_recording(f, "fast")
    back = opened.samples()
    assert back.sensors.tobytes() == rec.sensors.tobytes()
    assert back.truth.tobytes() == rec.truth.tobytes()


def test_one_thread_gives_the_same(tmp_path, params, monkeypatch):
    rec = simulated_recording(TwinSettings(duration_s=2.0, seed=3), params)
    f = tmp_path / "r.mcap"
    write_recording(f, Recording(rec.sensors, None, {}))
    many = load(f)
    monkeypatch.setattr(recording, "PARSE_THREADS", 1)
    monkeypatch.setattr(jr, "PARSE_THREADS", 1)
    one = load(f)
    assert one.sensors.tobytes() == many.sensors.tobytes() == rec.sensors.tobytes()
    assert one.truth is None


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_the_fast_path_never_reads_a_changed_text_wrong(params_rows, data):
    """Bytes of valid messages changed at random: the kernel either gives up (the general
    parser decides) or reads exactly what the JSON parser reads."""
    rows, text = params_rows
    raw = bytearray(text)
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.sampled_from(b'0123456789.-+eE,:{}"nul '))
    fast = jr.read_rows([(len(rows), bytes(raw))], rows.dtype)
    if fast is None:
        return
    try:
        parsed = orjson.loads(b"[" + bytes(raw) + b"]")
    except orjson.JSONDecodeError:
        raise AssertionError("the kernel read a text that is not JSON") from None
    assert len(parsed) == len(rows)
    for r, obj in zip(fast, parsed, strict=True):
        assert list(obj) == list(rows.dtype.names)
        for name in rows.dtype.names:
            want = obj[name]
            got = r[name]
            if want is None:
                assert np.isnan(got)
            else:
                assert same_bits(float(got), float(want)) and (
                    rows.dtype[name].kind == "f" or int(got) == want), name


@pytest.fixture(scope="module")
def params_rows(params):
    rec = simulated_recording(TwinSettings(duration_s=0.005, seed=4, dropout=0.3), params)
    return rec.sensors, rows_text(rec.sensors)
