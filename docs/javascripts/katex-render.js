// Typeset the site's mathematics with the vendored KaTeX (docs/javascripts/katex/),
// so pages render offline. pymdownx.arithmatex (generic mode) wraps every formula of
// the Markdown pages in .arithmatex with \( \) or \[ \] delimiters; the notebook
// pages (mkdocs-jupyter) keep the notebooks' own $ and $$ delimiters in their
// rendered Markdown cells. Only those elements are touched, never code.
(function () {
  function typeset(root) {
    if (typeof renderMathInElement !== "function") return;
    root.querySelectorAll(".arithmatex").forEach(function (el) {
      renderMathInElement(el, {
        delimiters: [
          { left: "\\(", right: "\\)", display: false },
          { left: "\\[", right: "\\]", display: true },
        ],
        throwOnError: false,
      });
    });
    root.querySelectorAll(".jp-MarkdownOutput, .jp-RenderedMarkdown").forEach(function (el) {
      renderMathInElement(el, {
        delimiters: [
          { left: "$$", right: "$$", display: true },
          { left: "$", right: "$", display: false },
          { left: "\\(", right: "\\)", display: false },
          { left: "\\[", right: "\\]", display: true },
        ],
        throwOnError: false,
      });
    });
  }
  if (typeof document$ !== "undefined") {
    document$.subscribe(function (ev) { typeset(ev.body || document.body); });
  } else {
    document.addEventListener("DOMContentLoaded", function () { typeset(document.body); });
  }
})();
