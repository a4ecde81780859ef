// The page checks itself; a browser test reads the verdict from the body's attributes.
window.robotmpcErrors = [];
window.addEventListener('error', function (e) { window.robotmpcErrors.push(String(e.message || e)); });
(function () {
  var original = console.error;
  console.error = function () { window.robotmpcErrors.push(Array.prototype.join.call(arguments, ' ')); original.apply(console, arguments); };
})();
function robotmpcDescribe(element) {
  var name = element.tagName.toLowerCase();
  if (element.id) { name += '#' + element.id; }
  if (element.className && typeof element.className === 'string') { name += '.' + element.className.split(' ').join('.'); }
  return name + ' "' + (element.textContent || '').trim().slice(0, 40) + '"';
}
window.addEventListener('load', function () {
  var body = document.body;
  var images = Array.prototype.slice.call(document.images);
  var broken = images.filter(function (img) { return !(img.complete && img.naturalWidth > 0); });
  var viewport = document.documentElement.clientWidth;
  var wide = Array.prototype.filter.call(document.querySelectorAll('body *'), function (element) {
    var box = element.getBoundingClientRect();
    return box.width > 0 && (box.right > viewport + 0.5 || box.left < -0.5);
  });
  body.setAttribute('data-images', String(images.length));
  body.setAttribute('data-broken-images', String(broken.length));
  body.setAttribute('data-errors', String(window.robotmpcErrors.length));
  body.setAttribute('data-viewport-width', String(viewport));
  body.setAttribute('data-scroll-width', String(document.documentElement.scrollWidth));
  body.setAttribute('data-too-wide', String(wide.length));
  body.setAttribute('data-too-wide-first', wide.length ? robotmpcDescribe(wide[0]) : '');
  body.setAttribute('data-checked', 'yes');
});
