#!/usr/bin/env python3
"""Writes the bad-input corpus of roadctx: malformed files of every input format, and
cases.json, which says for each file the roadctx command to run on it and what its error
must say. tests/bad_inputs.rs runs every case: no panic, a non-zero exit (or, for formats
whose bad parts are skipped and counted, the place reported), the file named.

Run from the repository root: python3 tests/bad_inputs/make_corpus.py
"""
import json
import os
import struct

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "files")
os.makedirs(OUT, exist_ok=True)
cases = []

GOOD = ('{"ts":"2026-01-15T08:00:00.100Z","frame":1,"object":"v1","class":"car","lat":40.75,'
        '"lon":-73.98,"speed_mps":12.3,"lane":"L1","lateral_offset_m":-0.31,"u":[0.7,0.6]}')


def write(name, data):
    path = os.path.join(OUT, name)
    with open(path, "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode("utf-8"))
    return name


def case(name, data, verb, expect, exit_nonzero=True):
    """verb: argv with {file} and {db} placeholders."""
    write(name, data)
    cases.append({"file": name, "args": verb, "expect": expect, "exit_nonzero": exit_nonzero})


INGEST = ["ingest", "--db", "{db}", "{file}"]

# ---- context records (JSONL) -----------------------------------------------------------
def rec_case(name, bad_line, expect):
    # a good line before and after: the good ones must be kept (checked by the test)
    case(name, GOOD + "\n" + bad_line + "\n" + GOOD.replace('"v1"', '"v2"') + "\n", INGEST, [":2: " + expect])

rec_case("rec_truncated.jsonl", GOOD[:40], "EOF while parsing")
rec_case("rec_missing_ts.jsonl", '{"object":"a","class":"car","lat":1,"lon":2}', "missing required field `ts`")
rec_case("rec_missing_lat.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lon":2}', "missing required field `lat`")
rec_case("rec_lat_string.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":"40.7","lon":2}', "field `lat`: invalid type")
rec_case("rec_lat_out_of_range.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":91,"lon":2}', "field `lat` is 91")
rec_case("rec_lon_huge.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":1e308}', "field `lon`")
rec_case("rec_number_overflow.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":1e999}', "field `lon` holds `1e999`: number out of range")
rec_case("rec_nan.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":NaN,"lon":2}', "expected value")
rec_case("rec_infinity.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":Infinity,"lon":2}', "expected value")
rec_case("rec_bad_time.jsonl", '{"ts":"2026-02-30T08:00:00Z","object":"a","class":"car","lat":1,"lon":2}', "field `ts` is `2026-02-30T08:00:00Z`")
rec_case("rec_time_no_zone.jsonl", '{"ts":"2026-01-15 08:00:00","object":"a","class":"car","lat":1,"lon":2}', "field `ts` is `2026-01-15 08:00:00`, expected an RFC 3339 time")
rec_case("rec_time_number.jsonl", '{"ts":1768464000,"object":"a","class":"car","lat":1,"lon":2}', "field `ts`: invalid type")
rec_case("rec_empty_object_id.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"","class":"car","lat":1,"lon":2}', "field `object` must be")
rec_case("rec_control_chars_id.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a\\u0000b","class":"car","lat":1,"lon":2}', "field `object` must be")
rec_case("rec_score_above_one.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"score":1.5}', "field `score` is 1.5")
rec_case("rec_negative_speed.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"speed_mps":-3}', "field `speed_mps` is -3")
rec_case("rec_u_strings.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"u":["high"]}', "field `u`: invalid type")
rec_case("rec_u_out_of_range.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"u":[0.5,7]}', "field `u` is 7")
rec_case("rec_bbox_short.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"bbox":[1,2,3]}', "field `bbox`: invalid length")
rec_case("rec_array_not_object.jsonl", '[1,2,3]', "invalid type")
rec_case("rec_deeply_nested.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"x":' + "[" * 5000 + "]" * 5000 + "}", "record nests deeper than")
rec_case("rec_duplicate_key.jsonl", '{"ts":"2026-01-15T08:00:00Z","ts":"2026-01-15T08:00:01Z","object":"a","class":"car","lat":1,"lon":2}', "duplicate field `ts`")
rec_case("rec_trailing_garbage.jsonl", GOOD + " xyz", "trailing characters")
rec_case("rec_huge_line.jsonl", '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"pad":"' + "x" * 200_000 + '"}', "line is longer than the limit")
# values the checks used to skip but the readers (query, export) refuse: never accepted
BASE = '{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,'
rec_case("rec_extra_number_overflow.jsonl", BASE + '"vendor":1e400}', "field `vendor` holds `1e400`: number out of range")
rec_case("rec_nested_number_overflow.jsonl", BASE + '"vendor":{"m":[1,-2.5E+400]}}', "field `vendor` holds `-2.5E+400`: number out of range")
rec_case("rec_extra_long_integer.jsonl", BASE + '"big":' + "9" * 400 + '}', "field `big` holds `9999")
rec_case("rec_extra_lone_surrogate.jsonl", BASE + '"note":"x\\ud800y"}', "field `note` holds a lone UTF-16 surrogate")
rec_case("rec_key_lone_surrogate.jsonl", BASE + '"vendor":{"\\udc00":1}}', "field `vendor` holds a lone UTF-16 surrogate")
write("rec_bad_utf8.jsonl", (GOOD + "\n").encode() + b'{"ts":"2026-01-15T08:00:00Z","object":"\xff\xfe","class":"car","lat":1,"lon":2}\n' + (GOOD.replace('"v1"', '"v2"') + "\n").encode())
cases.append({"file": "rec_bad_utf8.jsonl", "args": INGEST, "expect": [":2: line is not valid UTF-8"], "exit_nonzero": True})
import gzip
write("rec_gzip_truncated.jsonl.gz", gzip.compress(((GOOD + "\n") * 50).encode(), mtime=0)[:-30])
cases.append({"file": "rec_gzip_truncated.jsonl.gz", "args": INGEST, "expect": ["cannot read"], "exit_nonzero": True})

# ---- NMEA: bad sentences are counted and skipped, with their line -------------------------
NMEA_OK = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\n"
INSPECT = ["inspect", "{file}"]
case("nmea_bad_checksum.nmea", NMEA_OK + NMEA_OK.replace("*47", "*48"), INSPECT, ["2"], exit_nonzero=False)
case("nmea_truncated.nmea", NMEA_OK + NMEA_OK[:30] + "\n", INSPECT, ["2"], exit_nonzero=False)
case("nmea_binary_garbage.nmea", NMEA_OK.encode() + bytes(range(256)) + b"\n", INSPECT, ["2"], exit_nonzero=False)
case("nmea_no_checksum.nmea", NMEA_OK + NMEA_OK.split("*")[0] + "\n", INSPECT, ["2"], exit_nonzero=False)

# ---- KITTI calibration and labels ---------------------------------------------------------
P = " ".join(["1.0"] * 12)
case("calib_missing_p2.txt", f"P0: {P}\nP1: {P}\n", INSPECT, [], exit_nonzero=True)
case("calib_short_row.txt", f"P0: {P}\nP1: {P}\nP2: 1 2 3\nP3: {P}\nR0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: {P}\n", INSPECT, [":3"], exit_nonzero=True)
case("calib_not_a_number.txt", f"P0: {P}\nP1: {P}\nP2: {P.replace('1.0', 'abc', 1)}\nP3: {P}\nR0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: {P}\n", INSPECT, [":3"], exit_nonzero=True)
LABEL_OK = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n"
case("label_short.label", LABEL_OK + "Car 0.00 0 -1.58\n", ["inspect", "{file}"], [":2"], exit_nonzero=True)
case("label_not_numbers.label", LABEL_OK.replace("587.01", "left"), ["inspect", "{file}"], [":1"], exit_nonzero=True)

# ---- point clouds --------------------------------------------------------------------------
PCD_HEAD = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\n"
case("pcd_truncated_header.pcd", "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\n", INSPECT, [], exit_nonzero=True)
case("pcd_ascii_bad_number.pcd", PCD_HEAD + "DATA ascii\n1 2 3\n4 x 6\n", INSPECT, [":13"], exit_nonzero=True)
case("pcd_ascii_too_few_points.pcd", PCD_HEAD + "DATA ascii\n1 2 3\n", INSPECT, [], exit_nonzero=True)
write("pcd_binary_truncated.pcd", (PCD_HEAD + "DATA binary\n").encode() + struct.pack("<4f", 1, 2, 3, 4))
cases.append({"file": "pcd_binary_truncated.pcd", "args": INSPECT, "expect": [], "exit_nonzero": True})
case("pcd_absurd_points.pcd", PCD_HEAD.replace("WIDTH 2", "WIDTH 4000000000").replace("POINTS 2", "POINTS 4000000000") + "DATA binary\n", INSPECT, [], exit_nonzero=True)
write("velodyne_odd_length.bin", struct.pack("<4f", 1, 2, 3, 0.5) + b"\x00\x01\x02")
cases.append({"file": "velodyne_odd_length.bin", "args": INSPECT, "expect": [], "exit_nonzero": True})

# ---- images and audio ------------------------------------------------------------------
png = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + struct.pack(">IIBBBBB", 64, 64, 8, 2, 0, 0, 0)
case("image_truncated.png", png, INSPECT, [], exit_nonzero=True)
case("image_garbage.jpg", b"\xff\xd8\xff\xe0" + b"garbage" * 10, INSPECT, [], exit_nonzero=True)
case("audio_truncated.wav", b"RIFF\x24\x00\x00\x00WAVEfmt ", INSPECT, [], exit_nonzero=True)
case("audio_not_riff.wav", b"this is not a wav file at all", INSPECT, [], exit_nonzero=True)

# ---- rule files ----------------------------------------------------------------------------
CHECK = ["check", "{file}"]
case("rules_syntax_error.rules", "rule broken {\n  when object o:\n    o.speed_mps >\n}\n", CHECK, [":"], exit_nonzero=True)
case("rules_unbalanced.rules", "rule r {\n" * 3, CHECK, [":"], exit_nonzero=True)
case("rules_deeply_nested.rules", "rule deep {\n  when " + "(" * 5000 + "true" + ")" * 5000 + "\n}\n", CHECK, [], exit_nonzero=True)
case("rules_bad_utf8.rules", b"rule r \xff\xfe {\n}\n", CHECK, [], exit_nonzero=True)
case("rules_binary.rules", bytes(range(256)) * 4, CHECK, [], exit_nonzero=True)

# ---- clear messages for common mistakes -----------------------------------------------------
# a byte order mark before the first record is skipped: the good line after it is kept
write("rec_bom.jsonl", b"\xef\xbb\xbf" + (GOOD + "\n" + '{"object":"a","class":"car","lat":1,"lon":2}' + "\n" + GOOD.replace('"v1"', '"v2"') + "\n").encode())
cases.append({"file": "rec_bom.jsonl", "args": INGEST, "expect": [":2: missing required field `ts`"], "exit_nonzero": True})
# CR-only line ends make one long line: said so, not "trailing characters"
case("records_cr_only.jsonl", GOOD + "\r" + GOOD.replace('"v1"', '"v2"') + "\r", INGEST, [":1: line holds carriage returns (CR): lines must end in LF or CRLF"])
# a rule file with a byte order mark: the BOM is skipped, the error is on the line it is on
write("rules_bom.rules", b"\xef\xbb\xbf" + b"rule broken {\n  when o.speed_mps >\n}\n")
cases.append({"file": "rules_bom.rules", "args": ["check", "--error-format", "json", "{file}"], "expect": ['"line":3,"column":1'], "exit_nonzero": True})
case("label_14_fields.label", LABEL_OK.rsplit(" ", 1)[0] + "\n", INSPECT, [":1: expected 15 fields (16 with a score), found `14 fields`"], exit_nonzero=True)
case("nmea_all_garbage.nmea", "hello world\nthis is no NMEA\n$GPGGA,garbage*00\n", INSPECT, ["no valid NMEA sentence, 3 line(s) skipped"], exit_nonzero=True)
write("velodyne_nan.bin", struct.pack("<4f", 1, 2, 3, 0.5) + struct.pack("<4f", float("nan"), float("nan"), float("nan"), 0.1) + struct.pack("<4f", 4, 5, 6, 0.9))
cases.append({"file": "velodyne_nan.bin", "args": INSPECT, "expect": ["non-finite points: 1", "x: 1.000 .. 4.000 m"], "exit_nonzero": False})
wav0 = b"RIFF" + struct.pack("<I", 36 + 8) + b"WAVE" + b"fmt " + struct.pack("<IHHIIHH", 16, 1, 1, 0, 0, 2, 16) + b"data" + struct.pack("<I", 8) + b"\x00" * 8
case("audio_zero_hz.wav", wav0, ["audio", "features", "{file}"], ["expected a sample rate above 0 Hz", "found `0 Hz`"], exit_nonzero=True)

with open(os.path.join(HERE, "cases.json"), "w") as f:
    json.dump(cases, f, indent=1)
print(f"{len(cases)} cases in {OUT}")
