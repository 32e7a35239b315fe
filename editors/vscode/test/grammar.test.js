// The TextMate grammar on the shipped models: every non-blank character gets a scope of
// the grammar (none is left to the bare source.penps), and every scope the grammar names
// is given to some token of the models. Run: npm test (node's own test runner).
"use strict";

const test = require("node:test");
const assert = require("node:assert");
const fs = require("node:fs");
const path = require("node:path");
const vsctm = require("vscode-textmate");
const oniguruma = require("vscode-oniguruma");

const HERE = __dirname;
const GRAMMAR = path.join(HERE, "..", "syntaxes", "penps.tmLanguage.json");
const MODELS = path.join(HERE, "..", "..", "..", "models");

function models(dir) {
  const out = [];
  for (const entry of fs.readdirSync(dir, { withFileTypes: true })) {
    const p = path.join(dir, entry.name);
    if (entry.isDirectory()) out.push(...models(p));
    else if (entry.name.endsWith(".penps")) out.push(p);
  }
  return out.sort();
}

function scopeNames(node, out = new Set()) {
  if (Array.isArray(node)) node.forEach((x) => scopeNames(x, out));
  else if (node && typeof node === "object") {
    for (const [k, v] of Object.entries(node)) {
      if (k === "name" && typeof v === "string" && v.endsWith(".penps")) out.add(v);
      else scopeNames(v, out);
    }
  }
  return out;
}

async function loadGrammar() {
  const wasm = fs.readFileSync(require.resolve("vscode-oniguruma/release/onig.wasm"));
  await oniguruma.loadWASM(wasm.buffer.slice(wasm.byteOffset, wasm.byteOffset + wasm.byteLength));
  const registry = new vsctm.Registry({
    onigLib: Promise.resolve({
      createOnigScanner: (patterns) => new oniguruma.OnigScanner(patterns),
      createOnigString: (s) => new oniguruma.OnigString(s),
    }),
    loadGrammar: async (scopeName) =>
      scopeName === "source.penps"
        ? vsctm.parseRawGrammar(fs.readFileSync(GRAMMAR, "utf8"), GRAMMAR)
        : null,
  });
  return registry.loadGrammar("source.penps");
}

function tokenize(grammar, text) {
  const tokens = [];
  let state = vsctm.INITIAL;
  text.split(/\r?\n/).forEach((line, i) => {
    const r = grammar.tokenizeLine(line, state);
    for (const t of r.tokens) {
      tokens.push({ line: i + 1, col: t.startIndex + 1, text: line.slice(t.startIndex, t.endIndex), scopes: t.scopes });
    }
    state = r.ruleStack;
  });
  return tokens;
}

test("the shipped models are there", () => {
  assert.ok(models(MODELS).length >= 10, `models in ${MODELS}`);
});

test("every character of the shipped models is scoped, every scope is used", async () => {
  const grammar = await loadGrammar();
  const raw = JSON.parse(fs.readFileSync(GRAMMAR, "utf8"));
  const wanted = scopeNames(raw.repository);
  const hit = new Set();
  const unscoped = [];
  for (const file of models(MODELS)) {
    for (const t of tokenize(grammar, fs.readFileSync(file, "utf8"))) {
      const own = t.scopes.filter((s) => s !== "source.penps");
      own.forEach((s) => hit.add(s));
      if (t.text.trim() !== "" && own.length === 0) {
        unscoped.push(`${path.relative(MODELS, file)}:${t.line}:${t.col}: ${JSON.stringify(t.text)}`);
      }
    }
  }
  assert.deepStrictEqual(unscoped, [], "tokens left unscoped");
  const missed = [...wanted].filter((s) => !hit.has(s)).sort();
  assert.deepStrictEqual(missed, [], "scopes the models never hit");
});

test("the scopes of one line", async () => {
  const grammar = await loadGrammar();
  const line = 'membrane m1 one-parallel { var x[i] = 2.5e-3; max(x, 1) [e ->] 1|y; } # c';
  const got = tokenize(grammar, line)
    .filter((t) => t.text.trim() !== "")
    .map((t) => [t.text.trim(), t.scopes[t.scopes.length - 1]]);
  const want = {
    membrane: "keyword.control.penps",
    m1: "entity.name.type.membrane.penps",
    "one-parallel": "storage.modifier.mode.penps",
    var: "keyword.control.penps",
    "2.5e-3": "constant.numeric.penps",
    max: "support.function.penps",
    "->": "keyword.operator.arrow.penps",
    "|": "keyword.operator.repartition.penps",
    "# c": "comment.line.penps",
    y: "variable.other.penps",
  };
  for (const [text, scope] of Object.entries(want)) {
    assert.ok(got.some(([t, s]) => t === text && s === scope), `${text} -> ${scope}: ${JSON.stringify(got)}`);
  }
});
