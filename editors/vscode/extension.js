// Starts `roadctx lsp` (stdio) for `.rules` files.
const vscode = require("vscode");
const { LanguageClient } = require("vscode-languageclient/node");

let client;

function activate(context) {
  const command = vscode.workspace.getConfiguration("roadctx").get("server.path", "roadctx");
  const server = { command, args: ["lsp"] };
  client = new LanguageClient(
    "roadctx",
    "roadctx rules",
    { run: server, debug: server },
    { documentSelector: [{ scheme: "file", language: "roadctx" }] }
  );
  context.subscriptions.push(client);
  client.start();
}

function deactivate() {
  return client ? client.stop() : undefined;
}

module.exports = { activate, deactivate };
