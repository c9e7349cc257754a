// render.js GLB OUT.png WxH X,Y,Z,TX,TY,TZ,FOV [CHROMIUM]: scene.glb drawn
// by three.js (view.html) in headless Chromium, the canvas saved as
// OUT.png. A local HTTP server on 127.0.0.1 serves the page, three.js
// (node_modules) and the file, and takes the picture back by POST, so
// nothing depends on when Chromium would take a screenshot. Exit status 0
// with OUT.png written, else 1 with the reason on stderr (60 s at most).
'use strict';
const fs = require('fs');
const http = require('http');
const os = require('os');
const path = require('path');
const { spawn } = require('child_process');

const [glb, out, size, camera, chromium = 'chromium'] = process.argv.slice(2);
if (!glb || !out || !/^\d+x\d+$/.test(size || '') || !camera) {
    console.error('usage: node render.js GLB OUT.png WxH X,Y,Z,TX,TY,TZ,FOV [CHROMIUM]');
    process.exit(1);
}
const three = path.join(__dirname, 'node_modules', 'three');
const types = { '.html': 'text/html', '.js': 'text/javascript', '.glb': 'model/gltf-binary' };
let browser = null, done = false;
const profile = fs.mkdtempSync(path.join(os.tmpdir(), 'rb-chromium-'));

function finish(code, msg) {
    if (done)
        return;
    done = true;
    if (msg)
        (code ? console.error : console.log)(msg);
    server.close();
    // the profile goes once Chromium is gone (it writes there until then)
    const cleanup = () => {
        try {
            fs.rmSync(profile, { recursive: true, force: true });
        } catch (e) {
            /* a temporary directory left behind is no failure */
        }
        process.exit(code);
    };
    if (browser && browser.exitCode === null && browser.signalCode === null) {
        browser.removeAllListeners('exit');
        browser.on('exit', cleanup);
        browser.kill('SIGKILL');
        setTimeout(cleanup, 5000);
    } else {
        cleanup();
    }
}

const server = http.createServer((req, res) => {
    const url = new URL(req.url, 'http://x');
    if (req.method === 'POST') {
        const chunks = [];
        req.on('data', (c) => chunks.push(c));
        req.on('end', () => {
            res.end();
            const body = Buffer.concat(chunks).toString();
            if (url.pathname === '/shot' && body.startsWith('data:image/png;base64,')) {
                fs.writeFileSync(out, Buffer.from(body.slice(22), 'base64'));
                finish(0);
            } else {
                finish(1, 'the page failed: ' + body.slice(0, 300));
            }
        });
        return;
    }
    let file = null;
    if (url.pathname === '/' || url.pathname === '/view.html')
        file = path.join(__dirname, 'view.html');
    else if (url.pathname === '/scene.glb')
        file = glb;
    else if (url.pathname.startsWith('/three/') && !url.pathname.includes('..'))
        file = path.join(three, url.pathname.slice(7));
    if (!file || !fs.existsSync(file)) {
        res.writeHead(404);
        res.end();
        return;
    }
    res.writeHead(200, { 'Content-Type': types[path.extname(file)] || 'application/octet-stream' });
    fs.createReadStream(file).pipe(res);
});

server.listen(0, '127.0.0.1', () => {
    const port = server.address().port;
    const [w, h] = size.split('x');
    const page = `http://127.0.0.1:${port}/view.html?size=${size}&camera=${encodeURIComponent(camera)}`;
    browser = spawn(chromium, ['--headless=new', '--no-sandbox', '--disable-gpu-sandbox', '--use-angle=swiftshader',
                               '--enable-unsafe-swiftshader', '--no-first-run', '--disable-extensions',
                               `--user-data-dir=${profile}`, `--window-size=${w},${h}`, page],
                    { stdio: ['ignore', 'ignore', 'pipe'] });
    let log = '';
    browser.stderr.on('data', (d) => { log = (log + d).slice(-2000); });
    browser.on('error', (e) => finish(1, 'cannot run ' + chromium + ': ' + e.message));
    browser.on('exit', (c) => finish(1, 'chromium exited (' + c + ') before the page reported:\n' + log));
});
setTimeout(() => finish(1, 'no picture from the page within 60 s'), 60000);
