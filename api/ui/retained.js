// Drawing by updating what is already on the page: a redraw makes the same calls as a fresh drawing would
// (scene.el(name, attrs, parent) in order), and each call reuses the element drawn at that place the last
// time, setting only the attributes and text that changed. Rebuilding the top view, the cards and the bars
// from scratch at every answer cost the browser more than the answer's round trip (docs/ui.md "Speed").

const SVG = "http://www.w3.org/2000/svg";

export class Scene {
  constructor(root) {
    this.root = root;
    this.cursors = new Map();  // parent -> how many of its children this drawing has placed
  }

  /** Starts a drawing; what it does not place again is removed by end(). */
  begin() {
    this.cursors = new Map([[this.root, 0]]);
    return this;
  }

  /** The element `name` at the next place under `parent` (the root by default), with these attributes. */
  el(name, attrs = {}, parent = this.root) {
    const k = this.cursors.get(parent) || 0;
    this.cursors.set(parent, k + 1);
    let e = parent.children[k];
    if (!e || e.localName !== name) {
      const fresh = parent.namespaceURI === SVG || name === "svg" ? document.createElementNS(SVG, name) : document.createElement(name);
      if (e) parent.replaceChild(fresh, e);
      else parent.appendChild(fresh);
      e = fresh;
      e._drawn = {};
    }
    this.cursors.set(e, 0);
    const drawn = e._drawn || (e._drawn = {});
    for (const a of Object.keys(drawn)) {  // an element reused in another role keeps none of its old attributes
      if (!(a in attrs)) {
        e.removeAttribute(a);
        delete drawn[a];
      }
    }
    for (const [a, v] of Object.entries(attrs)) {
      const s = String(v);
      if (drawn[a] !== s) {
        e.setAttribute(a, s);
        drawn[a] = s;
      }
    }
    return e;
  }

  /** An element with text and no children (set only when it changed). */
  text(name, attrs, parent, text) {
    const e = this.el(name, attrs, parent);
    if (e._text !== text) {
      e.textContent = text;
      e._text = text;
    }
    this.cursors.set(e, e.children.length);  // its own text: nothing under it to trim
    return e;
  }

  /** Ends the drawing: the elements not placed again are removed. */
  end() {
    for (const [parent, k] of this.cursors) {
      while (parent.children.length > k) parent.lastElementChild.remove();
    }
  }
}

const scenes = new WeakMap();

/** The Scene of a root element (one per root, kept between drawings). */
export function sceneOf(root) {
  let s = scenes.get(root);
  if (!s) scenes.set(root, (s = new Scene(root)));
  return s.begin();
}
