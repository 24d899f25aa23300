// The trialstats report. Every number comes from the JSON passed as sys.inputs.data, which
// trialstats.report.content builds from the same DataFrames as the CSV files; this file only
// lays them out. Strings are inserted as text, never parsed as markup.
#let d = json(bytes(sys.inputs.data))

#set document(title: d.title, date: none)
#set page(
  paper: "a4",
  margin: (x: 2.1cm, top: 2.2cm, bottom: 2.2cm),
  numbering: "1 / 1",
  header: context {
    if counter(page).get().first() > 1 [
      #set text(size: 8pt, fill: luma(90))
      #d.title #h(1fr) trialstats #d.version
    ]
  },
)
#set text(font: "Libertinus Serif", size: 10pt, lang: "en")
#set par(justify: true, leading: 0.6em)
#set heading(numbering: "1.1")
#show heading.where(level: 1): it => { v(0.6em); it; v(0.2em) }
#show figure: set block(breakable: false)
#show figure.caption: set text(size: 9pt)
#show figure.where(kind: table): set figure.caption(position: top)

#let aligns = (l: left, r: right, c: center)

#let tbl(b) = {
  let ncol = b.header.len()
  let bold = b.at("bold_rows", default: ())
  let cells = b.rows.enumerate().map(((i, r)) => r.map(c => if bold.contains(i) {
    text(weight: "bold", c)
  } else { c })).flatten()
  let body = table(
    columns: if "widths" in b { b.widths.map(w => if w == "auto" { auto } else { eval(w) }) } else { ncol },
    align: (col, row) => aligns.at(b.align.at(col)) + horizon,
    stroke: (x, y) => (
      top: if y == 0 { 0.8pt } else if y == 1 { 0.5pt } else { 0pt },
      bottom: if y == b.rows.len() { 0.8pt } else { 0pt },
    ),
    inset: (x: 4pt, y: 2.6pt),
    table.header(..b.header.map(h => text(weight: "bold", h))),
    ..cells,
  )
  let fig = figure(text(size: b.at("size", default: 8.5) * 1pt, body), caption: b.caption,
    kind: table)
  // long tables may run on to the next page (the header repeats); short ones stay whole
  if b.rows.len() > 20 {
    show figure: set block(breakable: true)
    fig
  } else { fig }
}

#align(center)[
  #text(size: 17pt, weight: "bold", d.title) \
  #v(0.2em)
  #text(size: 10.5pt, d.subtitle)
]
#v(0.8em)

#for b in d.blocks {
  if b.kind == "heading" {
    heading(level: b.level, b.text)
  } else if b.kind == "par" {
    par(b.text)
  } else if b.kind == "note" {
    block(inset: (x: 8pt, y: 6pt), fill: luma(242), radius: 2pt, width: 100%, text(size: 9pt, b.text))
  } else if b.kind == "list" {
    list(..b.items)
  } else if b.kind == "table" {
    tbl(b)
  } else if b.kind == "figure" {
    figure(image(b.path, width: eval(b.at("width", default: "100%"))), caption: b.caption)
  } else if b.kind == "pagebreak" {
    pagebreak(weak: true)
  }
}
