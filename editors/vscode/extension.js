// The penps extension: starts `penps lsp` (the setting penps.server.command) for .penps
// and .pep files and talks to it over stdio.
"use strict";

const vscode = require("vscode");
const { LanguageClient } = require("vscode-languageclient/node");

let client;

function activate(context) {
  const [command, ...args] = vscode.workspace
    .getConfiguration("penps")
    .get("server.command", ["penps", "lsp"]);
  const server = { command, args };
  client = new LanguageClient(
    "penps",
    "penps language server",
    { run: server, debug: server },
    {
      documentSelector: [
        { scheme: "file", language: "penps" },
        { scheme: "file", language: "pep" },
      ],
    }
  );
  context.subscriptions.push({ dispose: () => client && client.stop() });
  return client.start();
}

function deactivate() {
  return client ? client.stop() : undefined;
}

module.exports = { activate, deactivate };
