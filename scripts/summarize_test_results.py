#!/usr/bin/env python3
"""Reads catkin's JUnit XML results; prints failures, a summary and 'N passed, N failed'.

Exit status 1 when a test failed or errored, or when no test ran at all."""
import glob
import os
import sys
import xml.etree.ElementTree as ET


def main(results_dir, log_path):
    passed = failed = skipped = 0
    failures = []
    files = sorted(glob.glob(os.path.join(results_dir, "**", "*.xml"), recursive=True))
    for path in files:
        try:
            root = ET.parse(path).getroot()
        except ET.ParseError as e:
            failed += 1
            failures.append("%s: unreadable result (%s)" % (os.path.basename(path), e))
            continue
        for case in root.iter("testcase"):
            name = "%s: %s.%s" % (os.path.basename(path), case.get("classname", ""), case.get("name", ""))
            bad = case.find("failure")
            if bad is None:
                bad = case.find("error")
            if bad is not None:
                failed += 1
                text = (bad.get("message") or "") + "\n" + (bad.text or "")
                out = root.find("system-out")
                if out is not None and out.text and not bad.text:
                    text += "\n" + out.text.strip()[-2000:]
                failures.append(name + "\n    " + text.strip().replace("\n", "\n    ")[:3000])
            elif case.find("skipped") is not None:
                skipped += 1
            else:
                passed += 1
    for f in failures:
        print("FAILED " + f)
    if failures and os.path.exists(log_path):
        print("(full output: %s)" % log_path)
    print("test results: %d files" % len(files))
    line = "%d passed, %d failed" % (passed, failed)
    if skipped:
        line += ", %d skipped" % skipped
    print(line)
    return 1 if failed or passed == 0 else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else ""))
