// MathJax 3 settings for pymdownx.arithmatex (generic mode): typeset only what arithmatex marked,
// written as \( ... \) inline and \[ ... \] displayed. The script itself is served from the site.
window.MathJax = {
  tex: {
    inlineMath: [["\\(", "\\)"]],
    displayMath: [["\\[", "\\]"]],
    processEscapes: true,
    processEnvironments: true,
  },
  options: {
    ignoreHtmlClass: ".*|",
    processHtmlClass: "arithmatex",
  },
};
