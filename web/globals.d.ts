// What the page's scripts find on `window`: uPlot's IIFE build (node_modules, loaded by
// index.html before app.js).
declare const uPlot: any;
