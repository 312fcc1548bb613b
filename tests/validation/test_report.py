"""jointvision.validation.report: plots and the PDF report."""

import numpy as np
import pdfplumber
import pytest

from jointvision.validation.report import flagged_spans, plot_tracking, write_pdf_report


class TestFlaggedSpans:
    def test_runs_of_flagged_frames(self):
        t = np.arange(10) * 0.1
        flagged = np.zeros(10, bool)
        flagged[[2, 3, 4, 7, 9]] = True
        spans = flagged_spans(t, flagged)
        assert np.allclose(spans, [(0.15, 0.45), (0.65, 0.75), (0.85, 0.95)])
        assert flagged_spans(t, np.zeros(10, bool)) == []


class TestPlotTracking:
    @pytest.mark.parametrize("truth", [True, False])
    def test_flagged_frames_and_truth(self, tmp_path, truth):
        rows = [{"t_s": k / 30, "angle_deg": "" if 10 <= k < 15 else k * 0.5,
                 **({"true_angle_deg": k * 0.5} if truth else {})} for k in range(30)]
        plot_tracking(rows, tmp_path / "a.png", title="t")
        assert (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"


class TestPdfReport:
    def test_tables_ruled_and_together(self, tmp_path):
        small = [{"method": f"m{i}", "rms_error_deg": 0.1 * i, "n": i} for i in range(4)]
        long = [{"step": i, "target_deg": float(i), "status": "ok"} for i in range(120)]
        wide = [{f"column_number_{j}_deg": float(j) for j in range(40)}]
        sections = [("First", [small]), ("Second", ["<p>a note &amp; more</p>", small]), ("Long", [long]),
                    ("Wide", [wide])]
        pages = write_pdf_report(tmp_path / "r.pdf", "Report", sections)
        with pdfplumber.open(str(tmp_path / "r.pdf")) as pdf:
            texts = [p.extract_text() or "" for p in pdf.pages]
            rules = [len(p.lines) for p in pdf.pages]
        assert len(texts) == pages
        # both small tables on the first page, each with its three rules
        assert "First" in texts[0] and "Second" in texts[0] and "a note & more" in texts[0] and rules[0] >= 6
        # the long table is continued with its header, its last row kept; every column of the wide one shown
        text = "\n".join(texts)
        assert "(continued)" in text and "119" in text
        assert all(f"column_number_{j}_deg" in text for j in range(40))
        assert pages <= 5  # measured: 4
