"""One self-contained HTML page per run (report.html) and per campaign: no network, every image
inline as a base64 PNG drawn by matplotlib."""

from bench.report.campaign import render_campaign_report
from bench.report.run import render_run_report

__all__ = ["render_campaign_report", "render_run_report"]
