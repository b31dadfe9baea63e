from fluorotrack.report.html import Page, Section, figures_html, markdown_to_html, write_index


def test_markdown_subset():
    md = "## Title\n\nSome text.\n\n| a | b |\n|---|---|\n| 1 | <2> |\n\n- one\n  - sub\n"
    out = markdown_to_html(md)
    assert "<h3>Title</h3>" in out
    assert "<p>Some text.</p>" in out
    assert "<th>a</th><th>b</th>" in out and "<td>&lt;2&gt;</td>" in out
    assert "---" not in out
    assert '<li>one</li><li class="sub">sub</li>' in out


def test_index_uses_relative_links(tmp_path):
    png = tmp_path / "plots" / "a.png"
    png.parent.mkdir()
    png.write_bytes(b"x")
    png.with_suffix(".svg").write_text("<svg/>")
    page = Page("T & co", intro=[("trial", "x")],
                sections=[Section("Plots", figures_html(tmp_path, [(png, "caption")]))])
    text = write_index(tmp_path / "index.html", page).read_text()
    assert '<img src="plots/a.png"' in text and 'href="plots/a.svg"' in text
    assert "T &amp; co" in text
    assert str(tmp_path) not in text
