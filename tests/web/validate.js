// validate.js FILE.glb: the Khronos glTF validator's verdict on one file,
// one line "errors E warnings W infos I hints H" on stdout, then each
// error and warning ("CODE pointer: message"). Exit status 0 if it ran
// (whatever it found), 1 if it could not.
'use strict';
const fs = require('fs');
const path = require('path');
const validator = require('gltf-validator');

const file = process.argv[2];
if (!file) {
    console.error('usage: node validate.js FILE.glb');
    process.exit(1);
}
const bytes = new Uint8Array(fs.readFileSync(file));
validator.validateBytes(bytes, {
    uri: path.basename(file),
    maxIssues: 100,
    // a .glb is self-contained: an external reference is itself a finding
    externalResourceFunction: (uri) => Promise.reject(new Error('external resource ' + uri)),
}).then((r) => {
    const i = r.issues;
    console.log(`errors ${i.numErrors} warnings ${i.numWarnings} infos ${i.numInfos} hints ${i.numHints}`);
    for (const m of i.messages)
        if (m.severity <= 1)
            console.log(`${m.code} ${m.pointer || ''}: ${m.message}`);
    if (process.env.RB_VALIDATE_ALL)
        for (const m of i.messages)
            if (m.severity > 1)
                console.log(`(info) ${m.code} ${m.pointer || ''}: ${m.message}`);
}).catch((e) => {
    console.error('validator failed: ' + e);
    process.exit(1);
});
